"""IMPALA's learner half (Espeholt et al. 2018): each rollout, as it arrives, is unrolled
through the learner's own model and corrected by V-trace for the policy that acted.

Workers act with parameters that may be several versions old and send their rollouts with
the behaviour log-probabilities (the rollout agent PPO uses, plus the observation after the
last step, which the learner values itself). The learner recomputes log-probabilities and
values with its current parameters, takes V-trace targets and advantages (a3c.losses.vtrace,
rho-bar and c-bar from --rho-bar and --c-bar), and takes one optimizer step on the
actor-critic loss. Rollouts more than --max-staleness versions old are dropped.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from a3c.losses import actor_critic_loss, vtrace
from a3c.wire.protocol import Message
from learner.base import Batch, Outcome, RolloutRule


class ImpalaRule(RolloutRule):
    def submit(self, worker: bytes, msg: Message, progress: float,
               live: set[bytes]) -> Outcome:
        lag, why = self.staleness(msg.version, self.cfg.ac.max_staleness)
        if why:
            return Outcome.drop(worker, lag)
        stats = self.learn(msg.tensors, progress)
        return Outcome(release=[worker], updates=1, staleness=[lag], stats=stats,
                       per_worker={worker: 1})

    def learn(self, ro: Batch, progress: float) -> dict[str, float]:
        """One optimizer step on the V-trace actor-critic loss of one rollout; bumps the
        version. With data-parallel learners (--learners) each rank takes a share of the
        rollout's env columns (V-trace runs down each column alone) and the gradients are
        averaged."""
        header: dict[str, Any] = {"op": "learn", "progress": progress}
        if self.group is not None:
            ro = self.group.share(ro, header)
            self.group.sync(self)
        return self.learn_share(ro, header)

    def learn_share(self, ro: Batch, header: dict[str, Any]) -> dict[str, float]:
        """The step on ``ro`` (this rank's share of a rollout, or all of it)."""
        cfg = self.cfg
        progress = float(header["progress"])
        t_len, n = ro["mask"].shape
        if n == 0:  # more ranks than the rollout's columns: this one adds nothing
            self.flat.zero_grad()
            self.reduce(0.0)
            norm, _ = self.step(progress)
            self.version += 1
            return {"grad_norm": norm}
        obs = self.tensor(np.concatenate([ro["obs"], ro["last_obs"][None]]))
        mask = self.tensor(ro["mask"])
        # the state after the last step is unused
        keep = torch.cat([mask, torch.ones(1, n, device=mask.device)])
        state = (self.tensor(ro["h0"]), self.tensor(ro["c0"])) if self.ac.recurrent else None
        scores, values = self.ac.unroll(obs, state, keep)  # [T+1, N, P], [T+1, N]
        head = self.ac.policy
        scores = scores[:-1].reshape(t_len * n, -1)
        actions = self.tensor(ro["actions"]).reshape(t_len * n, *head.spec.shape)
        logp = head.log_prob(scores, actions)
        with torch.no_grad():
            log_rhos = (logp.reshape(t_len, n) - self.tensor(ro["logp"])).cpu().numpy()
            v = values.detach().cpu().numpy()
        vs, adv = vtrace(log_rhos, ro["rewards"], v[:-1], v[1:], ro["terminated"], ro["dones"],
                         cfg.gamma, cfg.vtrace.rho_bar, cfg.vtrace.c_bar)
        loss, stats = actor_critic_loss(
            logp, head.entropy(scores), values[:-1].reshape(-1),
            self.tensor(adv).reshape(-1), self.tensor(vs).reshape(-1),
            mask.reshape(-1), cfg.ac.value_coef, cfg.ac.entropy_coef)
        stats.update(head.describe(scores))
        self.flat.zero_grad()
        loss.backward()
        if self.group is not None:  # the mean over every rank's columns
            self.reduce(float(ro["mask"].sum()))
        norm, _ = self.step(progress)
        self.version += 1
        real = ro["mask"] > 0
        stats["grad_norm"] = norm
        stats["rho_mean"] = float(np.exp(log_rhos)[real].mean()) if real.any() else 1.0
        return stats
