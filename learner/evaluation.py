"""Evaluations spread over the worker processes: the final one after the stop rule and, with
--eval-every, periodic ones during training (as stable-baselines3's EvalCallback, but in
parallel and without stopping the learner).

An evaluation is a snapshot of the parameters and a number of episodes, split into one share
per live worker. The learner answers a worker's next payload with its share (an EVAL message
carrying the snapshot) instead of parameters; the worker plays its episodes in a fresh
evaluation env (no training-only wrappers), heartbeats its progress, and reports the returns
(EVALUATED); the learner then answers with the current parameters (or, at the end, STOP).
A share whose worker is forgotten (silent past --heartbeat-timeout) is given up: a periodic
evaluation reports the episodes it got, the final one plays the rest in the learner.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from a3c.config.schema import TrainConfig
from a3c.wire.protocol import EVAL, Episode, Message
from a3c.wire.transport import name_of
from learner.base import Rule

SHARE_SEED_STRIDE = 1000  # each share's envs start at seed + stride * share


@dataclass
class Share:
    episodes: int
    seed: int
    sent: bool = False
    done: int = 0  # episodes played, from the worker's heartbeats
    results: list[Episode] | None = None
    given_up: bool = False


@dataclass
class Evaluation:
    """One evaluation of one parameter snapshot."""

    id: int
    kind: str  # "final" or "periodic"
    version: int
    env_steps: int
    greedy: bool
    params: np.ndarray  # the flat snapshot the workers load
    state: dict[str, torch.Tensor]  # the same as the model's state dict (for best.pt)
    started: float
    shares: dict[bytes, Share] = field(default_factory=dict)

    @property
    def total(self) -> int:
        return sum(s.episodes for s in self.shares.values())

    def played(self) -> int:
        return sum(len(s.results) if s.results is not None else s.done
                   for s in self.shares.values())

    def open_shares(self) -> dict[bytes, Share]:
        return {w: s for w, s in self.shares.items() if s.results is None and not s.given_up}

    def episodes(self) -> list[Episode]:
        return [e for s in self.shares.values() if s.results is not None for e in s.results]

    def returns(self) -> list[float]:
        return [ep.ret for ep in self.episodes()]

    def status(self, now: float) -> dict[str, object]:
        return {"id": self.id, "kind": self.kind, "version": self.version,
                "done": self.played(), "total": self.total,
                "elapsed_s": round(now - self.started, 1)}


class Evaluator:
    """The evaluations of one run: when one is due, who holds which share, what came back."""

    def __init__(self, cfg: TrainConfig, rule: Rule, log: Callable[[str], None], *,
                 save_best: Callable[[Evaluation], Path] | None = None,
                 write_failed: Callable[[str, OSError], None] | None = None):
        self.cfg = cfg
        self.rule = rule
        self.log = log
        self.save_best = save_best  # writes checkpoints/best.pt (LearnerRun.save_best)
        self.write_failed = write_failed
        self.current: Evaluation | None = None
        self.next_at = cfg.stop.eval_every  # env steps of the next periodic evaluation
        self.best = -math.inf
        self.ids = 0

    def due(self, env_steps: int) -> bool:
        """A periodic evaluation is due (and none is running)."""
        return bool(self.cfg.stop.eval_every) and self.current is None \
            and env_steps >= self.next_at

    def start(self, kind: str, workers: Collection[bytes], episodes: int, seed: int,
              env_steps: int, greedy: bool) -> Evaluation:
        """Snapshot the rule's parameters and split ``episodes`` over ``workers``."""
        self.ids += 1
        model = self.rule.model
        ev = Evaluation(self.ids, kind, self.rule.version, env_steps, greedy,
                        np.array(self.rule.params(), dtype=np.float32, copy=True),
                        {k: v.detach().clone() for k, v in model.state_dict().items()},
                        time.monotonic())
        members = list(workers)[:episodes]
        for i, identity in enumerate(members):
            n = episodes // len(members) + (i < episodes % len(members))
            ev.shares[identity] = Share(n, seed + SHARE_SEED_STRIDE * i)
        self.current = ev
        return ev

    def busy(self) -> set[bytes]:
        """Workers holding a share they have not reported (not training now)."""
        if self.current is None:
            return set()
        return {w for w, s in self.current.open_shares().items() if s.sent}

    def request(self, identity: bytes, seq: int, run_id: str) -> Message | None:
        """The EVAL message answering ``identity``'s request ``seq``, if it holds a share not
        yet sent."""
        ev = self.current
        share = ev.shares.get(identity) if ev is not None else None
        if ev is None or share is None or share.sent or share.given_up:
            return None
        share.sent = True
        return Message(EVAL, run_id=run_id, seq=seq, version=ev.version,
                       body={"id": ev.id, "episodes": share.episodes, "seed": share.seed,
                             "greedy": ev.greedy},
                       tensors={"params": ev.params})

    def progress(self, identity: bytes, ident: object, done: object) -> None:
        ev = self.current
        if ev is not None and ident == ev.id and isinstance(done, int) and identity in ev.shares:
            ev.shares[identity].done = max(0, min(done, ev.shares[identity].episodes))

    def report(self, identity: bytes, ident: int, episodes: list[Episode]) -> bool:
        """A worker's results; False if they answer nothing asked (another evaluation, the
        wrong number of episodes)."""
        ev = self.current
        share = ev.shares.get(identity) if ev is not None else None
        if ev is None or share is None or ident != ev.id or not share.sent \
                or share.results is not None or len(episodes) != share.episodes:
            return False
        share.results = episodes
        return True

    def give_up(self, live: Collection[bytes]) -> None:
        """Give up the shares of workers that are no longer live."""
        if self.current is not None:
            for identity, share in self.current.open_shares().items():
                if identity not in live:
                    share.given_up = True
                    self.log(f"evaluation {self.current.id}: worker "
                             f"{name_of(identity)} is gone; its "
                             f"{share.episodes} episodes are given up")

    def finished(self) -> Evaluation | None:
        """The current evaluation, taken, once no share is open."""
        ev = self.current
        if ev is None or ev.open_shares():
            return None
        self.current = None
        if ev.kind == "periodic":
            while self.next_at <= ev.env_steps:
                self.next_at += self.cfg.stop.eval_every
        return ev

    def tick(self, live: Collection[bytes], env_steps: int, seed: int) -> Evaluation | None:
        """During training: the periodic evaluation that has just ended, if any; start the
        next one over ``live`` when it is due."""
        ended = self.finished()
        if live and self.due(env_steps):
            self.start("periodic", live, self.cfg.stop.eval_every_episodes, seed, env_steps,
                       self.cfg.stop.eval_greedy)
        return ended

    def keep_if_best(self, ev: Evaluation, line: str) -> None:
        """Keep the parameters of ``ev`` as best.pt when it beats every earlier periodic
        evaluation (``line``: how the log shows it); a failed write is counted, not fatal."""
        if not self.is_best(ev) or self.save_best is None:
            return
        try:
            saved = f"saved {self.save_best(ev)}"
        except OSError as e:
            if self.write_failed is not None:
                self.write_failed("best.pt", e)
            saved = "best.pt not written"
        self.log(f"best evaluation so far: {line}; {saved}")

    def is_best(self, ev: Evaluation) -> bool:
        """Whether ``ev`` (with episodes) beats every earlier periodic evaluation."""
        returns = ev.returns()
        if not returns or statistics.fmean(returns) <= self.best:
            return False
        self.best = statistics.fmean(returns)
        return True
