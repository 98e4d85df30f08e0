"""A3C's and A2C's learner halves: apply workers' gradients of the actor-critic loss (the
vanilla policy gradient's workers send gradients too, and use A3C's half).

A3C applies each gradient the moment it arrives; one optimizer over the flat parameter vector
holds the statistics all workers share (the A3C paper's shared RMSProp, see learner.optim).
A2C waits for one gradient from every live worker at version v, averages them weighted by
their transitions (so the step equals one batched update on the union of the workers' data),
steps once, and only then releases v+1.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from a3c.config.schema import TrainConfig
from a3c.nn.models import Model
from a3c.wire.payloads import check_gradients
from a3c.wire.protocol import Message, parse_stats
from envs import EnvInfo
from learner.base import Barrier, Outcome, Rule


@dataclass
class Applied:
    """The outcome of one gradient: applied or dropped, and why."""

    applied: bool
    staleness: int
    grad_norm: float = 0.0
    lr: float = 0.0
    reason: str = ""


MAX_APPLY_BATCH = 16  # gradients one batched step combines at most (--apply-batch auto)


class A3CRule(Rule):
    """One optimizer step per accepted gradient, the moment it arrives; or, with
    ``--apply-batch auto``, one step for the gradients that arrived together (the socket loop
    calls ``flush`` after each drain of its socket): their transition-weighted mean, as A2C
    combines its workers', so a busy learner spends one optimizer step and one parameter
    reply on many gradients."""

    def __init__(self, model: Model, cfg: TrainConfig, env: EnvInfo):
        super().__init__(model, cfg, env)
        self.batching = cfg.ac.apply_batch == "auto"
        # worker, gradient, weight, lag, the gradient's norm as decoded
        self.pending: list[tuple[bytes, np.ndarray, int, int, float | None]] = []

    def check(self, msg: Message) -> None:
        check_gradients(msg, self.numel)

    def apply(self, grad: np.ndarray, version: int, progress: float,
              norm: float | None = None) -> Applied:
        """Apply a flat gradient computed at parameter ``version`` unless it is too stale
        (``norm``: its L2 norm, if known)."""
        staleness, why = self.staleness(version, self.cfg.ac.max_staleness)
        if why:
            return Applied(False, staleness, reason=why)
        norm, lr = self.step(progress, grad, norm)
        self.version += 1
        return Applied(True, staleness, norm, lr)

    def submit(self, worker: bytes, msg: Message, progress: float,
               live: set[bytes]) -> Outcome:
        if self.batching:
            staleness, why = self.staleness(msg.version, self.cfg.ac.max_staleness)
            if why:
                return Outcome.drop(worker, staleness)
            # the decoded array is kept as it is (no copy) until the batch is applied
            weight = max(parse_stats(msg.body).steps, 1)
            self.pending.append((worker, msg.tensors["grad"], weight, staleness,
                                 msg.norms.get("grad")))
            return self.flush(progress) if len(self.pending) >= MAX_APPLY_BATCH else Outcome()
        result = self.apply(msg.tensors["grad"], msg.version, progress, msg.norms.get("grad"))
        if not result.applied:
            return Outcome.drop(worker, result.staleness)
        return Outcome(release=[worker], updates=1, staleness=[result.staleness],
                       stats={"grad_norm": result.grad_norm}, per_worker={worker: 1},
                       applied=1)

    def flush(self, progress: float) -> Outcome:
        """Apply the gradients held since the last flush as one step."""
        pending, self.pending = self.pending, []
        if not pending:
            return Outcome()
        if len(pending) == 1:  # exactly the step of one gradient on arrival
            _, grad, _, _, known = pending[0]
            norm, _ = self.step(progress, grad, known)
        else:
            combine(self, [(g, w) for _, g, w, *_ in pending])
            norm, _ = self.step(progress)
        self.version += 1
        credit: dict[bytes, int] = {}
        for worker, *_ in pending:
            credit[worker] = credit.get(worker, 0) + 1
        return Outcome(release=[w for w, *_ in pending], updates=1,
                       staleness=[lag for _, _, _, lag, _ in pending],
                       stats={"grad_norm": norm, "apply_batch": float(len(pending))},
                       per_worker=credit, applied=len(pending))


def combine(rule: Rule, grads: list[tuple[np.ndarray, int]]) -> None:
    """The transitions-weighted mean of flat gradients, summed in the rule's flat gradient
    buffer on its device (each added straight from its decoded array: no copy on the host)."""
    total = sum(w for _, w in grads)
    (first, w0), *rest = grads
    buffer = rule.grad_part
    torch.mul(rule.tensor(first), w0 / total, out=buffer)
    for g, w in rest:
        buffer.add_(rule.tensor(g), alpha=w / total)


class A2CRule(A3CRule):
    """Synchronous: average one gradient per live worker at version v, then step."""

    def __init__(self, model: Model, cfg: TrainConfig, env: EnvInfo):
        super().__init__(model, cfg, env)
        self.barrier: Barrier[tuple[np.ndarray, int]] = Barrier(cfg.ac.sync_timeout)

    def submit(self, worker: bytes, msg: Message, progress: float,
               live: set[bytes]) -> Outcome:
        lag, why = self.staleness(msg.version, 0)  # computed before the last step: too late
        if why:
            return Outcome.drop(worker, lag)
        weight = max(parse_stats(msg.body).steps, 1)
        self.barrier.add(worker, (np.array(msg.tensors["grad"]), weight), time.monotonic())
        return self._maybe_step(live, progress)

    def tick(self, now: float, live: set[bytes], progress: float) -> Outcome:
        return self._maybe_step(live, progress, now)

    def _maybe_step(self, live: set[bytes], progress: float,
                    now: float | None = None) -> Outcome:
        if not self.barrier.due(live, time.monotonic() if now is None else now):
            return Outcome()
        members = self.take(self.barrier)
        combine(self, list(members.values()))
        norm, _ = self.step(progress)
        self.version += 1
        return Outcome(release=list(members), updates=1, staleness=[0] * len(members),
                       missed=len(live - members.keys()), stats={"grad_norm": norm},
                       per_worker={w: 1 for w in members}, applied=len(members))
