"""When a run stops: the training return reaching its target (confirmed by an evaluation,
unless --stop-on window), the step budget, the time limit or a request (a signal, a test)."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from typing import Any

from a3c.config.schema import StopConfig

MAX_BACKOFF = 8  # windows of episodes between failed confirmations, at most


class StopRules:
    """The stop rules of one run and the running window of training returns they judge.

    The window is compared with the target after every booked episode. Under ``--stop-on
    window`` its reaching the target stops the run; under ``eval`` (the default) it asks for
    a confirmation (``wants_confirmation``), an evaluation of the current parameters that the
    socket loop runs and hands to ``confirmed``: the run stops only if that reaches the
    target. After a failed confirmation the next waits for a new window of episodes (twice as
    many after each further failure, at most MAX_BACKOFF windows)."""

    def __init__(self, cfg: StopConfig, target: float | None, recent: Iterable[float] = ()):
        self.cfg = cfg
        self.target = target
        self.recent: deque[float] = deque(recent, maxlen=cfg.target_window)
        self.reason: str | None = None
        # a confirmation needs evaluation episodes: with none, the window rule stands
        self.confirm = cfg.stop_on == "eval" and cfg.eval_episodes > 0
        self.booked = 0  # episodes booked in this session
        self.reached = False  # the window reached the target since the last confirmation
        self.confirming = False  # a confirmation is running
        self.confirm_after = 0  # booked episodes before the next confirmation may start
        self.confirmations: list[dict[str, Any]] = []
        self.reached_window: float | None = None
        self.failed_checks = 0  # complete confirmations below the target

    def request(self, reason: str) -> None:
        """Stop for ``reason`` (the first reason given wins)."""
        if self.reason is None:
            self.reason = reason

    def add_return(self, ret: float) -> None:
        self.recent.append(ret)
        self.booked += 1
        mean = self.window()
        if self.target is not None and mean is not None and mean >= self.target \
                and self.booked >= self.confirm_after and not self.reached:
            self.reached = True
            self.reached_window = mean  # what the confirmation judges

    def window(self) -> float | None:
        """The mean of the last --target-window training returns (None until that many)."""
        if len(self.recent) < self.cfg.target_window:
            return None
        return sum(self.recent) / len(self.recent)

    def check(self, env_steps: int, wall_s: float) -> str | None:
        """Apply the rules; the reason to stop, if any."""
        if self.reached and not self.confirm:
            self.request("target")
        elif env_steps >= self.cfg.total_steps:
            self.request("total_steps")
        else:
            self.check_time(wall_s)
        return self.reason

    def check_time(self, wall_s: float) -> str | None:
        """The time limit alone (the other rules judge what was learned from)."""
        if self.cfg.time_limit and wall_s >= self.cfg.time_limit:
            self.request("time_limit")
        return self.reason

    def wants_confirmation(self) -> bool:
        """The window reached the target: evaluate the current parameters now."""
        return self.confirm and self.reached and not self.confirming and self.reason is None

    def confirmed(self, env_steps: int, returns: list[float], wanted: int,
                  version: int = 0) -> bool:
        """A confirmation's result: whether it stops the run. One that lost episodes (a
        worker gone) is not judged and runs again at once; one below the target lets
        training go on for a new window of episodes first."""
        self.confirming = False
        self.reached = False
        mean = sum(returns) / len(returns) if returns else None
        complete = len(returns) >= wanted > 0
        passed = complete and mean is not None and self.target is not None \
            and mean >= self.target
        self.confirmations.append({"env_steps": env_steps, "version": version,
                                   "window": self.reached_window,
                                   "eval_mean": None if mean is None else round(mean, 4),
                                   "episodes": len(returns), "passed": passed})
        if passed:
            self.request("target")
        elif complete:
            # a new window of episodes first, twice as many after each failed check (at most
            # MAX_BACKOFF windows): a run that hovers near its target does not spend as much
            # time evaluating as training
            self.failed_checks += 1
            windows = min(2 ** (self.failed_checks - 1), MAX_BACKOFF)
            self.confirm_after = self.booked + windows * max(self.cfg.target_window,
                                                             self.cfg.eval_every_episodes)
        else:
            self.reached = True  # judged again with all its episodes
        return passed
