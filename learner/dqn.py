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

import numpy as np
import torch
import torch.nn.functional as F

from a3c.losses import double_dqn_target, q_learning_update
from a3c.models import QNetwork, QTable
from a3c.protocol import Message, ProtocolError, require
from learner.base import Outcome, Rule
from learner.replay import Replay

MAX_STEPS_PER_PAYLOAD = 256  # learning owed beyond this waits for the next payload


def check_transitions(msg: Message, obs_shape: tuple[int, ...], obs_dtype: str,
                      n_actions: int) -> tuple[int, int]:
    """Validate a transitions chunk (see learner.replay); returns (T, N)."""
    actions = msg.tensors.get("actions")
    if actions is None or actions.ndim != 2 or 0 in actions.shape:
        raise ProtocolError("shape", "transitions need actions [T, N]")
    t_len, n = actions.shape
    fields = ("rewards", "terminated", "dones", "mask")
    require(msg, {"obs": (t_len + 1, n, *obs_shape), "first": (t_len + 1, n),
                  "actions": (t_len, n), **{k: (t_len, n) for k in fields}},
            {"obs": obs_dtype, "first": "bool", "actions": "int64",
             **{k: "float32" for k in fields}})
    if actions.min() < 0 or actions.max() >= n_actions:
        raise ProtocolError("body", f"actions outside [0, {n_actions})")
    return t_len, n


class DQNRule(Rule):
    payload = "transitions"

    def __init__(self, model: QNetwork, cfg: Any, obs_space: Any, n_actions: int,
                 frame_stack: int = 1):
        super().__init__(model, cfg)
        self.q = model
        self.target = copy.deepcopy(model).requires_grad_(False)
        self.obs_shape = tuple(obs_space.shape)
        # stacked frames travel as the newest frame only (workers.agents.TransitionAgent)
        self.wire_shape = (1, *self.obs_shape[1:]) if frame_stack > 1 else self.obs_shape
        self.obs_dtype = np.dtype(obs_space.dtype).name
        self.n_actions = n_actions
        self.replay = Replay(cfg.buffer_size, self.obs_shape, obs_space.dtype, gamma=cfg.gamma,
                             n_step=cfg.n_step, stack=frame_stack, prioritized=cfg.prioritized,
                             alpha=cfg.per_alpha, seed=cfg.seed)
        self.learner_steps = 0
        self.owed = 0.0
        self.published = self.flat.numpy().copy()

    def params(self) -> np.ndarray:
        return self.published

    def check(self, msg: Message) -> None:
        check_transitions(msg, self.wire_shape, self.obs_dtype, self.n_actions)

    def submit(self, worker: bytes, msg: Message, progress: float,
               live: set[bytes]) -> Outcome:
        tn = msg.tensors
        added = self.replay.add(worker, tn["obs"], tn["first"], tn["actions"], tn["rewards"],
                                tn["terminated"], tn["dones"], tn["mask"])
        if len(self.replay) < self.cfg.learning_starts:
            return Outcome(release=[worker], staleness=[self.version - msg.version])
        self.owed += added * self.cfg.replay_ratio / self.cfg.batch_size
        steps = min(int(self.owed), MAX_STEPS_PER_PAYLOAD)
        self.owed -= steps
        losses = [self.learn_step(progress) for _ in range(steps)]
        stats = {k: float(np.mean([s[k] for s in losses])) for k in losses[0]} if losses else {}
        stats["replay_size"] = float(len(self.replay))
        return Outcome(release=[worker], updates=steps, staleness=[self.version - msg.version],
                       stats=stats, per_worker={worker: steps})

    def beta(self, progress: float) -> float:
        return self.cfg.per_beta + (1.0 - self.cfg.per_beta) * min(1.0, progress)

    def learn_step(self, progress: float) -> dict[str, float]:
        b = self.replay.sample(self.cfg.batch_size, self.beta(progress))
        obs, next_obs = torch.from_numpy(b.obs), torch.from_numpy(b.next_obs)
        q = self.q.q_values(obs).gather(-1, torch.from_numpy(b.actions)[:, None]).squeeze(-1)
        with torch.no_grad():
            y = double_dqn_target(torch.from_numpy(b.returns), torch.from_numpy(b.discounts),
                                  self.q.q_values(next_obs), self.target.q_values(next_obs))
        weights = torch.from_numpy(b.weights)
        loss = (weights * F.smooth_l1_loss(q, y, reduction="none")).mean()
        self.flat.zero_grad()
        loss.backward()
        norm, _ = self.step(progress)
        self.replay.update_priorities(b.slots, (y - q).detach().numpy())
        self.learner_steps += 1
        if self.learner_steps % self.cfg.target_update == 0:
            self._update_target()
        if self.learner_steps % self.cfg.param_interval == 0:
            self.published = self.flat.numpy().copy()
            self.version += 1
        return {"td_loss": loss.item(), "q_mean": q.mean().item(), "grad_norm": norm}

    def _update_target(self) -> None:
        with torch.no_grad():
            for t, p in zip(self.target.parameters(), self.q.parameters(), strict=True):
                if self.cfg.tau >= 1.0:
                    t.copy_(p)
                else:
                    t.lerp_(p, self.cfg.tau)

    def state_dict(self) -> dict[str, Any]:
        state = {**super().state_dict(), "target": self.target.state_dict(),
                 "learner_steps": self.learner_steps, "owed": self.owed,
                 "published": torch.from_numpy(self.published.copy())}
        if self.cfg.checkpoint_replay:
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
    payload = "transitions"

    def __init__(self, model: QTable, cfg: Any, obs_space: Any, n_actions: int):
        super().__init__(model, cfg)
        self.n_states = int(obs_space.n)
        self.n_actions = n_actions
        self.table = self.flat.numpy().reshape(self.n_states, n_actions)
        self.published = self.flat.numpy().copy()
        self.since_publish = 0

    def params(self) -> np.ndarray:
        return self.published

    def check(self, msg: Message) -> None:
        check_transitions(msg, (), "int64", self.n_actions)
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
        if self.since_publish >= self.cfg.param_interval:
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
