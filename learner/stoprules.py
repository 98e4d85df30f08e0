"""When a run stops: the training return reaching its target, the step budget, the time limit
or a request (a signal, a test)."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

from a3c.config.schema import StopConfig


class StopRules:
    """The stop rules of one run and the running window of training returns they judge."""

    def __init__(self, cfg: StopConfig, target: float | None, recent: Iterable[float] = ()):
        self.cfg = cfg
        self.target = target
        self.recent: deque[float] = deque(recent, maxlen=cfg.target_window)
        self.reason: str | None = None

    def request(self, reason: str) -> None:
        """Stop for ``reason`` (the first reason given wins)."""
        if self.reason is None:
            self.reason = reason

    def add_return(self, ret: float) -> None:
        self.recent.append(ret)

    def window(self) -> float | None:
        """The mean of the last --target-window training returns (None until that many)."""
        if len(self.recent) < self.cfg.target_window:
            return None
        return sum(self.recent) / len(self.recent)

    def check(self, env_steps: int, wall_s: float) -> str | None:
        """Apply the rules; the reason to stop, if any."""
        mean = self.window()
        if self.target is not None and mean is not None and mean >= self.target:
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
