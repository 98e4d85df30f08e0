"""What every update rule offers the learner's socket loop, and the pieces rules share.

A rule receives validated payloads (``submit``) and the passage of time (``tick``), and says
in an ``Outcome`` which workers' requests are answered now: an asynchronous rule answers the
sender at once, a synchronous one holds every worker at version v until the step that makes
v+1. Rules never touch sockets.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np
import torch

from a3c.config.algorithms import algorithm, load
from a3c.config.schema import TrainConfig
from a3c.losses import clip_scale
from a3c.nn.models import ActorCritic, Model, build_model, signature_extra
from a3c.nn.params import FlatParams, model_signature
from a3c.wire.payloads import RolloutSchema, check_rollout
from a3c.wire.protocol import Message
from envs import EnvInfo
from learner.optim import make_optimizer, slice_state

T = TypeVar("T")


@dataclass
class Outcome:
    """What handling a payload (or a tick) did."""

    release: list[bytes] = field(default_factory=list)  # workers to answer with parameters
    updates: int = 0  # optimizer steps (or table updates) taken
    dropped: int = 0  # payloads judged too stale to use
    missed: int = 0  # live workers a synchronous step went on without
    staleness: list[int] = field(default_factory=list)
    stats: dict[str, float] = field(default_factory=dict)  # loss terms computed on the learner
    per_worker: dict[bytes, int] = field(default_factory=dict)  # updates credited per worker
    applied: int = 0  # payloads the updates used

    def __post_init__(self) -> None:
        if self.updates and not self.applied:  # a rule that does not say: one per update
            self.applied = self.updates

    @classmethod
    def drop(cls, worker: bytes, lag: int) -> Outcome:
        """A payload not used (too stale, or from a version this rule has not made)."""
        return cls(release=[worker], dropped=1, staleness=[lag])


class Rule:
    """Base of the update rules: the model, its flat parameters, optimizer and version.

    Every rule is built the same way, ``Rule(model, cfg, env)``, by the learner from its
    algorithm's record (a3c.config.algorithms); the record also names the payload kind the socket
    loop hands it."""

    host_only = False  # True: the rule works on numpy views of the parameters (no GPU)

    def __init__(self, model: Model, cfg: TrainConfig, env: EnvInfo):
        self.model = model
        self.cfg = cfg
        self.env = env
        self.flat = FlatParams(model)
        self.device = self.flat.device  # the model's (the learner moves it before building us)
        self.part = (0, self.flat.numel)  # the slice of the flat vector this learner owns
        self.optimizer = self._optimizer(self.flat.numel)
        self.version = 0
        self.loaded: dict[str, Any] | None = None  # of the checkpoint restored (--resume)
        self.group: Any = None  # --learners: the data-parallel group (learner.dataparallel)
        # a worker's slot (the learner's roster sets it): synchronous rules combine their
        # members in slot order, so a seeded run sums in the same order every time
        self.slot_of: Callable[[bytes], int] = lambda worker: 0
        # told a synchronous step's members, in slot order, before the step is taken (the
        # learner merges their normalization statistics then, in that order: see take)
        self.on_take: Callable[[list[bytes]], None] = lambda workers: None

    def take(self, barrier: Barrier[T]) -> dict[bytes, T]:
        """A due barrier's members in slot order, ``on_take`` told them first: what a step
        combines is then summed in one order, whatever order the payloads came in."""
        members = barrier.take(self.slot_of)
        self.on_take(list(members))
        return members

    def _optimizer(self, numel: int) -> Any:
        o = self.cfg.optim
        return make_optimizer(o.optimizer, numel, rms_alpha=o.rms_alpha, rms_eps=o.rms_eps,
                              adam_eps=o.adam_eps, rms_eps_inside=o.rms_eps_inside,
                              device=self.device)

    def own(self, lo: int, hi: int) -> None:
        """Own only the slice [lo, hi) of the flat vector (a learner shard's, --learner-shards):
        gradients of that slice are checked and applied, its optimizer state kept."""
        self.part = (lo, hi)
        self.optimizer = self._optimizer(hi - lo)

    @property
    def numel(self) -> int:
        """The length of the gradients this rule takes (its slice's)."""
        lo, hi = self.part
        return hi - lo

    @property
    def grad_part(self) -> torch.Tensor:
        """The flat gradient buffer's slice this rule steps with."""
        lo, hi = self.part
        return self.flat.grad[lo:hi]

    def params(self) -> np.ndarray:
        """The whole parameter vector (a view: copy before keeping it); a shard's slices of
        it are as its shards last said."""
        return self.flat.numpy()

    def owned(self) -> np.ndarray:
        """The parameters workers get from this learner: its slice (a view)."""
        lo, hi = self.part
        return self.flat.numpy()[lo:hi]

    def learning_rate(self, progress: float) -> float:
        """Linear annealing to 0 over the step budget (``progress`` in [0, 1])."""
        if not self.cfg.optim.lr_anneal:
            return self.cfg.optim.lr
        return self.cfg.optim.lr * max(0.0, 1.0 - progress)

    def check(self, msg: Message) -> None:
        """Raise ProtocolError unless ``msg`` carries this rule's payload with the right shapes."""
        raise NotImplementedError

    def staleness(self, version: int, bound: int) -> tuple[int, str]:
        """How many versions behind the current one a payload made at ``version`` is, and why
        it must be dropped: '' when within ``bound``, 'stale' beyond it, 'future' for a
        version this rule has not made (a worker of another run, or a restarted learner's)."""
        lag = self.version - version
        return lag, "future" if lag < 0 else "stale" if lag > bound else ""

    def submit(self, worker: bytes, msg: Message, progress: float,
               live: set[bytes]) -> Outcome:
        """Use a validated payload from ``worker`` (``live``: the workers known now)."""
        raise NotImplementedError

    def tick(self, now: float, live: set[bytes], progress: float) -> Outcome:
        """Time passes (synchronous rules go on without late workers)."""
        return Outcome()

    def flush(self, progress: float) -> Outcome:
        """The socket loop drained what had arrived: use what this rule held for that."""
        return Outcome()

    def expect_workers(self, n: int) -> None:
        """A synchronous rule holds its first step until ``n`` workers are live."""
        barrier = getattr(self, "barrier", None)
        if isinstance(barrier, Barrier):
            barrier.expected = n

    def tensor(self, x: np.ndarray) -> torch.Tensor:
        """A payload's array as a tensor on the learner's device (on the CPU, over the
        received buffer: read, never written; a3c.wire.protocol quiets torch's warning)."""
        t = torch.from_numpy(np.ascontiguousarray(x))
        return t if self.device.type == "cpu" else t.to(self.device, non_blocking=True)

    def step(self, progress: float, grad: np.ndarray | None = None,
             norm: float | None = None) -> tuple[float, float]:
        """Clip the gradient and take one optimizer step; (norm before clipping, lr). The
        gradient is the flat buffer's (clipped in place), or ``grad`` (a received one, whose
        ``norm`` the decoder found): that is read where it lies, never copied, and clipped by
        the optimizer's ``scale``."""
        max_norm = self.cfg.optim.max_grad_norm
        scale = 1.0
        lo, hi = self.part
        if grad is None:
            used = self.grad_part
            norm = clip_grad_norm(used, max_norm)
        else:
            grad = np.asarray(grad, dtype=np.float32)
            if norm is None:
                norm = math.sqrt(float(np.dot(grad, grad)))
            used = self.tensor(grad)
            scale = clip_scale(norm, max_norm)  # clipped inside the step: no scaled copy
        lr = self.learning_rate(progress)
        with torch.no_grad():  # the flat buffer is every parameter: one step moves them all
            self.optimizer.step(self.flat.data[lo:hi], used, lr, scale)
        return norm, lr

    def reduce(self, weight: float, extras: list[float] | None = None) -> list[float]:
        """Data-parallel learners (--learners): the flat gradient, of a loss averaged over
        ``weight`` samples, becomes the mean over every rank's samples; ``extras`` (each a sum
        over this rank's samples) summed over the ranks, divided by all their samples."""
        assert self.group is not None
        total, sums = self.group.reduce_gradient(self.flat.grad, weight, extras or [])
        return [x / total if total else 0.0 for x in sums]

    def learn_share(self, share: Batch, header: dict[str, Any]) -> dict[str, float]:
        """A data-parallel rank's part of one update (the rules that have ranks define it)."""
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        return {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "version": self.version}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])  # copies onto the model's device
        # what a sharded or data-parallel head hands its peers (not the whole checkpoint: a
        # replay in it would be held for the run)
        self.loaded = {"optimizer": state["optimizer"], "shards": state.get("shards", [])}
        lo, hi = self.part
        self.optimizer.load_state_dict(slice_state(state["optimizer"], lo, hi))
        self.version = int(state["version"])


class RolloutRule(Rule):
    """A rule fed rollouts (ppo, impala): its actor-critic and the rollouts' schema, whose
    bootstrap observation the algorithm's record says whether to expect."""

    def __init__(self, model: Model, cfg: TrainConfig, env: EnvInfo):
        super().__init__(model, cfg, env)
        assert isinstance(model, ActorCritic)
        self.ac = model
        space = env.observation_space
        self.schema = RolloutSchema(tuple(space.shape or ()), np.dtype(space.dtype).name,
                                    model.policy.spec, model.lstm_size,
                                    algorithm(cfg.algo).bootstrap_obs)

    def check(self, msg: Message) -> None:
        check_rollout(msg, self.schema)


def clip_grad_norm(grad: torch.Tensor, max_norm: float) -> float:
    """Scale ``grad`` in place to at most ``max_norm`` (0: no clipping); the norm before."""
    norm = float(torch.linalg.vector_norm(grad))
    scale = clip_scale(norm, max_norm)
    if scale != 1.0:
        grad.mul_(scale)
    return norm

Batch = dict[str, np.ndarray]


class Barrier(Generic[T]):
    """One payload per live worker at the current version, or whoever came by a deadline."""

    def __init__(self, timeout: float):
        self.timeout = timeout
        self.members: dict[bytes, T] = {}  # worker -> what the rule keeps of its payload
        self.opened: float | None = None
        self.expected = 0  # until this many workers are live (once), wait for them

    def add(self, worker: bytes, item: T, now: float) -> None:
        if not self.members:
            self.opened = now
        self.members[worker] = item

    def due(self, live: set[bytes], now: float) -> bool:
        """Every live worker is in, or the first arrival waited ``timeout`` seconds. Until
        ``expected`` workers have been live at once (or one wait timed out), fewer are not
        enough: the first step waits for the workers still starting."""
        if not self.members:
            return False
        assert self.opened is not None
        if now - self.opened >= self.timeout:
            self.expected = 0
            return True
        if len(live) < self.expected:
            return False
        self.expected = 0
        return live <= self.members.keys()

    def take(self, order: Callable[[bytes], Any] | None = None) -> dict[bytes, T]:
        """The members, by ``order`` of their workers (else by arrival), and a new barrier."""
        members, self.members, self.opened = self.members, {}, None
        if order is not None:
            members = {w: members[w] for w in sorted(members, key=lambda w: (order(w), w))}
        return members


def rule_for(cfg: TrainConfig, env: EnvInfo, device: torch.device | None = None
             ) -> tuple[Rule, str]:
    """The run's update rule on a new model of its config (on ``device``), and the model's
    signature (what the learner, its shards and ranks compare)."""
    model = build_model(cfg, env.observation_space, env.action_space)
    signature = model_signature(model, signature_extra(cfg, env.observation_space,
                                                       env.action_space))
    if device is not None:
        model = model.to(device)
    rule: Rule = load(algorithm(cfg.algo).rule)(model, cfg, env)
    return rule, signature


def say(text: str) -> None:
    """A line to stderr; lost, not fatal, when its file cannot be written (a full disk)."""
    try:
        print(text, file=sys.stderr, flush=True)
    except OSError:
        pass
