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

import numpy as np
import torch

from a3c.config import TrainConfig
from a3c.losses import actor_critic_loss, vtrace
from a3c.models import ActorCritic, Model
from a3c.payloads import check_rollout
from a3c.protocol import Message
from envs import EnvInfo
from learner.base import Outcome, Rule
from learner.ppo import Batch, rollout_schema


class ImpalaRule(Rule):
    def __init__(self, model: Model, cfg: TrainConfig, env: EnvInfo):
        super().__init__(model, cfg, env)
        assert isinstance(model, ActorCritic)
        self.ac = model
        self.schema = rollout_schema(model, env, bootstrap_obs=True)

    def check(self, msg: Message) -> None:
        check_rollout(msg, self.schema)

    def submit(self, worker: bytes, msg: Message, progress: float,
               live: set[bytes]) -> Outcome:
        lag = self.version - msg.version
        if lag < 0 or lag > self.cfg.ac.max_staleness:
            return Outcome(release=[worker], dropped=1, staleness=[lag])
        stats = self.learn(msg.tensors, progress)
        return Outcome(release=[worker], updates=1, staleness=[lag], stats=stats,
                       per_worker={worker: 1})

    def learn(self, ro: Batch, progress: float) -> dict[str, float]:
        """One optimizer step on the V-trace actor-critic loss of one rollout; bumps the
        version."""
        cfg = self.cfg
        t_len, n = ro["mask"].shape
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
        norm, _ = self.step(progress)
        self.version += 1
        real = ro["mask"] > 0
        stats["grad_norm"] = norm
        stats["rho_mean"] = float(np.exp(log_rhos)[real].mean()) if real.any() else 1.0
        return stats
