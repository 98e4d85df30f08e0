"""The learner's half of --norm-obs and --norm-reward: each payload's statistics delta is
checked and merged into the model's running statistics (a3c.nn.normalize explains the design).

A payload of a run that normalizes carries, beside its own tensors, ``norm_obs_n`` [1],
``norm_obs_mean`` and ``norm_obs_m2`` (the observation shape), and the same three for
``norm_ret`` ([1] each): the count, mean and M2 of what its worker saw since its last
payload. They are taken off the message before the rule checks its own tensors, checked, and
merged only once the whole payload has been accepted, so a rejected payload changes nothing.

What is checked, as for the counts (learner.trust): a count is a whole number no larger than
the observations (or rewarded steps) the payload can cover; means and spreads are finite and
within what the float64 merge can hold (and observation means within the space's bounds,
where it has them); M2 is not negative. A keyed worker's honest-looking statistics still
weigh in proportion to their count, as its gradients do.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from a3c.config.algorithms import Algorithm
from a3c.config.schema import TrainConfig
from a3c.nn.normalize import OBS, RET, RunningNorm
from a3c.wire.protocol import Message, ProtocolError, Stats
from envs import EnvInfo

MAX_ABS_MEAN = 1e8  # beyond this a mean (or a standard deviation) is garbage, not data


@dataclass
class Delta:
    """One statistic's delta from one payload."""

    prefix: str
    n: float
    mean: np.ndarray
    m2: np.ndarray


class NormStats:
    """Takes, checks and merges the statistics deltas of payloads."""

    def __init__(self, norm: RunningNorm | None, algo: Algorithm, cfg: TrainConfig,
                 env: EnvInfo):
        self.norm = norm
        self.algo = algo
        self.cfg = cfg
        space = env.observation_space
        self.low = self.high = None
        if isinstance(space, gym.spaces.Box):
            self.low = np.asarray(space.low, dtype=np.float64)
            self.high = np.asarray(space.high, dtype=np.float64)

    def take(self, msg: Message) -> list[Delta]:
        """Remove the ``norm_*`` tensors from ``msg`` and check their shapes and values; a
        run without normalization leaves them (the rule then rejects them as unexpected)."""
        if self.norm is None:
            return []
        out = []
        for prefix in (OBS, RET):
            if not self.norm.enabled(prefix):
                continue
            names = [f"{prefix}_n", f"{prefix}_mean", f"{prefix}_m2"]
            missing = [k for k in names if k not in msg.tensors]
            if missing:
                raise ProtocolError("shape", f"a payload of this run carries {', '.join(names)}"
                                             f"; {', '.join(missing)} missing")
            n, mean, m2 = (msg.tensors.pop(k) for k in names)
            shape = self.norm.shape_of(prefix)
            for name, arr, want in ((names[0], n, (1,)), (names[1], mean, shape),
                                    (names[2], m2, shape)):
                if arr.dtype != np.float64 or tuple(arr.shape) != want:
                    raise ProtocolError("shape", f"{name!r} must be float64 {want}, got "
                                                 f"{arr.dtype.name} {tuple(arr.shape)}")
            count = float(n[0])
            if count < 0 or count != int(count):
                raise ProtocolError("body", f"{names[0]!r} must be a whole count, got {count}")
            if (m2 < 0).any():
                raise ProtocolError("body", f"{names[2]!r} must not be negative")
            if count and (np.abs(mean).max() > MAX_ABS_MEAN
                          or (m2 / count).max() > MAX_ABS_MEAN ** 2):
                raise ProtocolError("body", f"{prefix} statistics beyond +/-{MAX_ABS_MEAN:g}")
            if prefix == OBS and count and self.low is not None and self.high is not None \
                    and ((mean < self.low - 1e-6) | (mean > self.high + 1e-6)).any():
                raise ProtocolError("body", "an observation mean outside the observation "
                                            "space")
            out.append(Delta(prefix, count, np.array(mean), np.array(m2)))
        return out

    def check_counts(self, deltas: list[Delta], msg: Message, stats: Stats) -> None:
        """ProtocolError('counts') when a delta counts more samples than the payload (with
        ``stats``, its booked steps) can cover: one observation per env and vector step (and
        the first observations of the envs), one return per counted step."""
        mask = msg.tensors.get("mask")
        vector_steps = max(mask.size if mask is not None else 0,
                           self.algo.max_gradient_steps(self.cfg, stats))
        for d in deltas:
            bound = (vector_steps + self.cfg.envs_per_worker) if d.prefix == OBS else stats.steps
            if d.n > bound:
                raise ProtocolError("counts", f"{d.prefix}_n counts {d.n:.0f} samples; this "
                                              f"payload covers at most {bound}")

    def merge(self, deltas: list[Delta]) -> None:
        """Merge accepted deltas into the model's statistics."""
        if self.norm is None:
            return
        for d in deltas:
            self.norm.merge(d.prefix, d.n, d.mean, d.m2)
