"""The vanilla policy gradient's worker half (REINFORCE, Williams 1992; the seed's chapter 2).

The worker steps its envs until ``--batch-episodes`` episodes (default: one per env) have
ended since its last gradient, then sends the gradient of

    -mean_t log pi(a_t|s_t) * A_t,   A_t = normalize(G_t)  or, with --baseline,
                                     A_t = normalize(G_t - V(s_t)) and V regressed on G_t

over every step of those whole episodes, where G_t is the discounted return to the episode's
end (a3c.losses.episode_returns) and normalize standardizes over the batch. The learner
applies it as A3C applies its gradients (learner.a3c.A3CRule).

Steps are kept from the start of the oldest episode still running, so an episode that spans
two gradients is used once, whole, in the second. Log-probabilities are recomputed with the
parameters the worker holds when it builds the gradient (one unroll from a zero LSTM state:
every episode starts from one).
"""

from __future__ import annotations

import numpy as np
import torch

from a3c.acting.stepper import Stepper
from a3c.config.schema import TrainConfig
from a3c.losses import actor_critic_loss, episode_returns, normalize_advantages
from a3c.nn.params import FlatParams
from workers.agents import Payload, Tick, actor_critic_of


class EpisodeAgent:
    """pg: gradients over whole episodes."""

    def __init__(self, cfg: TrainConfig, stepper: Stepper, flat: FlatParams, slot: int,
                 seed: int):
        self.cfg = cfg
        self.stepper = stepper
        self.model = actor_critic_of(stepper)
        self.flat = flat
        self.batch = cfg.pg.batch_episodes or stepper.n
        n = stepper.n
        # per step since the buffer's start: observations, actions, rewards, flags [N]
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.rewards: list[np.ndarray] = []
        self.dones: list[np.ndarray] = []
        self.valid: list[np.ndarray] = []
        self.used: list[np.ndarray] = []  # steps of episodes already in a gradient
        self.start = np.zeros(n, dtype=np.int64)  # where each env's running episode began
        if self.model.recurrent:
            # the buffer is unrolled from a zero state: keep it aligned with the acting state
            stepper.reset_model_state()

    def produce(self, tick: Tick) -> Payload:
        s = self.stepper
        ended, steps = 0, 0
        while ended < self.batch:
            scores, _, next_state = s.policy()
            actions = s.act(scores)
            self.obs.append(np.array(s.obs))
            tr = s.advance(actions, next_state)
            self.actions.append(actions)
            self.rewards.append(tr.reward)
            self.dones.append(tr.done.astype(np.float32))
            self.valid.append(tr.valid)
            self.used.append(np.zeros(s.n, dtype=bool))
            steps += int(tr.valid.sum())
            ended += int(tr.done.sum())
            # an episode that ends at step t starts again after its reset step, t + 2
            self.start[tr.done] = len(self.obs) + 1
            if tick is not None:
                tick()
        tensors, losses = self._gradient()
        self._trim()
        return tensors, losses, steps

    def _gradient(self) -> tuple[dict[str, np.ndarray], dict[str, float]]:
        cfg = self.cfg
        dones = np.stack(self.dones)
        valid = np.stack(self.valid)
        t_len = len(self.obs)
        # steps of episodes that ended within the buffer and are not in a gradient yet
        ends_after = np.flip(np.maximum.accumulate(np.flip(dones, 0), 0), 0) > 0
        mask = valid & ends_after & ~np.stack(self.used)
        returns = episode_returns(np.stack(self.rewards), dones, cfg.gamma)
        obs = torch.from_numpy(np.stack(self.obs))
        keep = torch.from_numpy(valid.astype(np.float32))
        n = obs.shape[1]
        state = self.model.initial_state(n)
        scores, values = self.model.unroll(obs, state, keep)
        m = torch.from_numpy(mask.astype(np.float32)).reshape(-1)
        g = torch.from_numpy(returns).reshape(-1)
        values = values.reshape(-1)
        adv = g - values.detach() if cfg.pg.baseline else g
        head = self.model.policy
        scores = scores.reshape(t_len * n, -1)
        actions = torch.from_numpy(np.stack(self.actions)).reshape(-1, *head.spec.shape)
        loss, stats = actor_critic_loss(
            head.log_prob(scores, actions), head.entropy(scores), values,
            normalize_advantages(adv, m), g, m,
            cfg.ac.value_coef if cfg.pg.baseline else 0.0, cfg.ac.entropy_coef)
        self.flat.zero_grad()
        loss.backward()
        for u, used in zip(self.used, mask, strict=True):
            u |= used
        stats["batch_steps"] = float(mask.sum())
        return {"grad": self.flat.grad_numpy()}, stats

    def _trim(self) -> None:
        """Drop the steps before the oldest running episode began (all used or reset)."""
        first = int(self.start.min())
        if first <= 0:
            return
        for buf in (self.obs, self.actions, self.rewards, self.dones, self.valid, self.used):
            del buf[:first]
        self.start -= first

    def on_env_steps(self, env_steps: int) -> None:
        pass
