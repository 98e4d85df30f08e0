"""DQN's and tabular Q-learning's learner halves: they own the experience and learn from it.

DQN: transitions go into the replay; for every env step received the learner owes
--replay-ratio sampled transitions of learning, paid in steps of --batch-size with the Double
DQN target, a target network (copied or Polyak-averaged every --target-update steps) and the
Huber loss (weighted by importance weights under prioritized replay). Workers act with the
parameters published every --param-interval learner steps: that is the version.

Q-learning: the table is updated transition by transition, in arrival order, and published
every --param-interval updates.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from a3c.config.schema import TrainConfig
from a3c.losses import double_dqn_target, q_learning_update
from a3c.nn.models import Model, QNetwork
from a3c.wire.payloads import check_transitions, discrete_actions
from a3c.wire.protocol import Message, ProtocolError
from envs import EnvInfo
from learner.base import Outcome, Rule
from learner.replay import Replay

MAX_STEPS_PER_PAYLOAD = 256  # learning owed beyond this waits for the next payload


def n_discrete(space: gym.Space, what: str) -> int:
    if not isinstance(space, gym.spaces.Discrete):
        raise TypeError(f"{what} must be Discrete, not {space}")
    return int(space.n)


class DQNRule(Rule):
    def __init__(self, model: Model, cfg: TrainConfig, env: EnvInfo):
        super().__init__(model, cfg, env)
        assert isinstance(model, QNetwork)
        self.q = model
        self.target = copy.deepcopy(model).requires_grad_(False)
        space = env.observation_space
        self.obs_shape = tuple(space.shape or ())
        # stacked frames travel as the newest frame only (workers.agents.TransitionAgent)
        stack = env.frame_stack
        self.wire_shape = (1, *self.obs_shape[1:]) if stack > 1 else self.obs_shape
        self.obs_dtype = np.dtype(space.dtype).name
        self.n_actions = n_discrete(env.action_space, "dqn's action space")
        self.actions = discrete_actions(self.n_actions)
        d = cfg.dqn
        self.replay = Replay(d.buffer_size, self.obs_shape, np.dtype(space.dtype),
                             gamma=cfg.gamma, n_step=d.n_step, stack=stack,
                             prioritized=d.prioritized, alpha=d.per_alpha, seed=cfg.seed)
        self.learner_steps = 0
        self.owed = 0.0
        self.published = self.flat.numpy().copy()

    def params(self) -> np.ndarray:
        return self.published

    def check(self, msg: Message) -> None:
        check_transitions(msg, self.wire_shape, self.obs_dtype, self.actions)

    def submit(self, worker: bytes, msg: Message, progress: float,
               live: set[bytes]) -> Outcome:
        tn = msg.tensors
        added = self.replay.add(worker, tn["obs"], tn["first"], tn["actions"], tn["rewards"],
                                tn["terminated"], tn["dones"], tn["mask"])
        d = self.cfg.dqn
        if len(self.replay) < d.learning_starts:
            return Outcome(release=[worker], staleness=[self.version - msg.version])
        self.owed += added * d.replay_ratio / d.batch_size
        steps = min(int(self.owed), MAX_STEPS_PER_PAYLOAD)
        self.owed -= steps
        losses = [self.learn_step(progress) for _ in range(steps)]
        stats = {k: float(np.mean([s[k] for s in losses])) for k in losses[0]} if losses else {}
        stats["replay_size"] = float(len(self.replay))
        return Outcome(release=[worker], updates=steps, staleness=[self.version - msg.version],
                       stats=stats, per_worker={worker: steps})

    def beta(self, progress: float) -> float:
        return self.cfg.dqn.per_beta + (1.0 - self.cfg.dqn.per_beta) * min(1.0, progress)

    def learn_step(self, progress: float) -> dict[str, float]:
        b = self.replay.sample(self.cfg.dqn.batch_size, self.beta(progress))
        obs, next_obs = self.tensor(b.obs), self.tensor(b.next_obs)
        q = self.q.q_values(obs).gather(-1, self.tensor(b.actions)[:, None]).squeeze(-1)
        with torch.no_grad():
            y = double_dqn_target(self.tensor(b.returns), self.tensor(b.discounts),
                                  self.q.q_values(next_obs), self.target.q_values(next_obs))
        weights = self.tensor(b.weights)
        loss = (weights * F.smooth_l1_loss(q, y, reduction="none")).mean()
        self.flat.zero_grad()
        loss.backward()
        norm, _ = self.step(progress)
        self.replay.update_priorities(b.slots, (y - q).detach().cpu().numpy())
        self.learner_steps += 1
        if self.learner_steps % self.cfg.dqn.target_update == 0:
            self._update_target()
        if self.learner_steps % self.cfg.explore.param_interval == 0:
            self.published = self.flat.numpy().copy()
            self.version += 1
        return {"td_loss": loss.item(), "q_mean": q.mean().item(), "grad_norm": norm}

    def _update_target(self) -> None:
        with torch.no_grad():
            for t, p in zip(self.target.parameters(), self.q.parameters(), strict=True):
                if self.cfg.dqn.tau >= 1.0:
                    t.copy_(p)
                else:
                    t.lerp_(p, self.cfg.dqn.tau)

    def state_dict(self) -> dict[str, Any]:
        state = {**super().state_dict(), "target": self.target.state_dict(),
                 "learner_steps": self.learner_steps, "owed": self.owed,
                 "published": torch.from_numpy(self.published.copy())}
        if self.cfg.dqn.checkpoint_replay:
            state["replay"] = self.replay.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.target.load_state_dict(state["target"])
        self.learner_steps = int(state["learner_steps"])
        self.owed = float(state["owed"])
        self.published = state["published"].numpy().copy()
        if "replay" in state:
            self.replay.load_state_dict(state["replay"])


class QLearnRule(Rule):
    host_only = True  # the table is a numpy view of the flat parameters
    def __init__(self, model: Model, cfg: TrainConfig, env: EnvInfo):
        super().__init__(model, cfg, env)
        self.n_states = n_discrete(env.observation_space, "qlearn's observation space")
        self.n_actions = n_discrete(env.action_space, "qlearn's action space")
        self.actions = discrete_actions(self.n_actions)
        self.table = self.flat.numpy().reshape(self.n_states, self.n_actions)
        self.published = self.flat.numpy().copy()
        self.since_publish = 0

    def params(self) -> np.ndarray:
        return self.published

    def check(self, msg: Message) -> None:
        check_transitions(msg, (), "int64", self.actions)
        obs = msg.tensors["obs"]
        if obs.min() < 0 or obs.max() >= self.n_states:
            raise ProtocolError("body", f"states outside [0, {self.n_states})")

    def submit(self, worker: bytes, msg: Message, progress: float,
               live: set[bytes]) -> Outcome:
        tn = msg.tensors
        obs, mask = tn["obs"], tn["mask"] > 0
        # transitions in time order, env by env within a step
        t_idx, n_idx = np.nonzero(mask)
        q_learning_update(self.table, obs[t_idx, n_idx], tn["actions"][t_idx, n_idx],
                          tn["rewards"][t_idx, n_idx], obs[t_idx + 1, n_idx],
                          tn["terminated"][t_idx, n_idx] > 0, self.learning_rate(progress),
                          self.cfg.gamma)
        updates = len(t_idx)
        self.since_publish += updates
        if self.since_publish >= self.cfg.explore.param_interval:
            self.published = self.flat.numpy().copy()
            self.version += 1
            self.since_publish = 0
        return Outcome(release=[worker], updates=updates, staleness=[self.version - msg.version],
                       per_worker={worker: updates})

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "published": torch.from_numpy(self.published.copy())}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.published = state["published"].numpy().copy()
