"""What the learner believes of the counts workers report.

Each payload carries the worker's env steps and finished episodes (return, length). They move
the stop rules, the schedules (annealed over env steps) and the checkpointed counters, so the
learner books only what it can verify or bound, and rejects a message (reason ``counts``,
counted like every rejection, nothing of it booked) whose claims break one of these:

- **steps**: a rollout or transitions chunk shows its real transitions (its mask): the claim
  must equal them. A gradient shows nothing, so its claim is bounded by what the algorithm
  lets one payload cover (``Algorithm.max_gradient_steps``: envs x t_max for a3c and a2c).
- **episodes**: at most one per counted step; each at least one step and, where the env has a
  time limit, at most that many steps long; each return finite and, where the env's reward per
  step is bounded (``EnvInfo.reward_range``), within those bounds times its length.
- **backing**: the lengths of the episodes one worker reports add up to no more than the steps
  counted for it since it joined, plus one episode per env already under way when it joined.

So no single message moves a stop rule or a schedule by more than one payload of real work
could: a forged "2^40 steps" or a return of 1e300 is rejected and counted, and a hostile peer
that wants to end a run must send as many well-formed payloads as real workers would (each
also judged by the update rule).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from a3c.config.algorithms import Algorithm
from a3c.config.schema import TrainConfig
from a3c.wire.protocol import Message, ProtocolError, Stats
from envs import EnvInfo

# where the env has no time limit, an episode under way when a worker joined is taken to be
# at most this long (the backing check's allowance per env)
UNLIMITED_EPISODE = 1_000_000


@dataclass
class Backing:
    """One worker's steps counted and episode lengths reported since it joined."""

    steps: int = 0
    lengths: int = 0


class Trust:
    """Verifies and bounds the counts in payloads before the learner books them."""

    def __init__(self, algo: Algorithm, cfg: TrainConfig, env: EnvInfo):
        self.algo = algo
        self.cfg = cfg
        self.max_length = env.max_episode_steps
        self.reward_range = env.reward_range
        self.allowance = cfg.envs_per_worker * (env.max_episode_steps or UNLIMITED_EPISODE)

    def steps(self, msg: Message, stats: Stats) -> int:
        """The env steps a validated payload covers; ProtocolError('counts') when its claim
        is not what it shows (rollouts, transitions) or more than one payload may cover."""
        mask = msg.tensors.get("mask")
        if mask is not None:
            shown = int(np.count_nonzero(mask))
            if stats.steps != shown:
                raise ProtocolError("counts", f"claims {stats.steps} env steps, but its "
                                              f"mask shows {shown}")
            return shown
        bound = self.algo.max_gradient_steps(self.cfg, stats)
        if stats.steps > bound:
            raise ProtocolError("counts", f"claims {stats.steps} env steps; one payload of "
                                          f"this run covers at most {bound}")
        return stats.steps

    def episodes(self, stats: Stats, steps: int | None, backing: Backing) -> None:
        """ProtocolError('counts') unless the episodes are possible for ``steps`` of this env
        and backed by the steps counted for this worker (``backing``, updated when they
        are). ``steps`` None: a stats message, which shows no steps of its own and may report
        only episodes of steps already counted."""
        eps = stats.episodes
        if steps is None:
            if stats.steps:
                raise ProtocolError("counts", "a stats message shows no env steps to count; "
                                              "steps travel with payloads")
            steps = 0
        elif len(eps) > steps:
            raise ProtocolError("counts", f"{len(eps)} episodes ended in {steps} env steps")
        lo, hi = self.reward_range or (-math.inf, math.inf)
        for ret, length, _ in eps:
            if length < 1 or (self.max_length is not None and length > self.max_length):
                raise ProtocolError("counts", f"an episode of {length} steps (this env's "
                                              f"limit: {self.max_length or 'none'})")
            if not (lo * length - 1e-6 <= ret <= hi * length + 1e-6) or not math.isfinite(ret):
                raise ProtocolError("counts", f"a return of {ret:.6g} over {length} steps is "
                                              f"outside this env's reward range [{lo}, {hi}] "
                                              "per step")
        total = sum(ep.length for ep in eps)
        if backing.lengths + total > backing.steps + steps + self.allowance:
            raise ProtocolError("counts", f"episodes of {backing.lengths + total} steps in all "
                                          f"from a worker counted for {backing.steps + steps}")
        backing.steps += steps
        backing.lengths += total
