"""The worker halves that several algorithms share: how they act, what payload they build.

    GradientAgent     sample from the policy; the gradient of the actor-critic loss (a3c, a2c)
    RolloutAgent      sample from the policy; the rollout with behaviour log-probabilities
                      (ppo; impala, whose rollouts also carry the bootstrap observation)
    TransitionAgent   epsilon-greedy on action values; transitions (dqn, qlearn)

Each algorithm's record (a3c.config.algorithms) names its agent, which the worker builds as
``Agent(cfg, stepper, flat, slot, seed)``; the record also says whether the worker pipelines
(computes its next payload while the learner answers the previous one, one version of lag) or
waits for the step its payload belongs to (a2c, synchronous ppo).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from a3c.acting.stepper import Stepper, epsilon_greedy
from a3c.config.algorithms import algorithm
from a3c.config.schema import TrainConfig
from a3c.nn.models import ActorCritic
from a3c.nn.params import FlatParams
from envs import frame_stack
from workers.a3c import A3CGradients
from workers.rollout import RolloutCollector

Tick = Callable[[], None] | None
Payload = tuple[dict[str, np.ndarray], dict[str, float], int]  # tensors, stats, real steps


class Agent(Protocol):
    """The worker half of an algorithm, built as ``Agent(cfg, stepper, flat, slot, seed)``."""

    def produce(self, tick: Tick) -> Payload:
        """Act in the envs and build the next payload: its tensors, loss terms for the stats,
        and the real env steps it covers. ``tick`` runs after every env step (heartbeats)."""
        ...

    def on_env_steps(self, env_steps: int) -> None:
        """The run's env steps, as the learner's last reply told them (schedules)."""
        ...


def actor_critic_of(stepper: Stepper) -> ActorCritic:
    model = stepper.model
    if not isinstance(model, ActorCritic):
        raise TypeError(f"this agent needs an actor-critic, not {type(model).__name__}")
    return model


class GradientAgent:
    """a3c and a2c: the n-step actor-critic gradient over each rollout."""

    def __init__(self, cfg: TrainConfig, stepper: Stepper, flat: FlatParams, slot: int,
                 seed: int):
        model = actor_critic_of(stepper)
        # a recurrent model steps through time either way: its gradient comes from the acting
        # pass's graph; a feed-forward one acts without a graph and learns from one batched
        # forward pass over the rollout, whose backward has a T-th of the graph's nodes
        self.collector = RolloutCollector(stepper, model, cfg.t_max,
                                          keep_graph=model.core is not None)
        self.builder = A3CGradients(model, flat, cfg)

    def produce(self, tick: Tick) -> Payload:
        ro = self.collector.collect(tick)
        tensors, losses = self.builder.build(ro)
        return tensors, losses, ro.steps

    def on_env_steps(self, env_steps: int) -> None:
        pass


class RolloutAgent:
    """ppo and impala: the rollout itself (a3c.wire.payloads.check_rollout is its schema); the
    learner computes the advantages. Where the record asks for it, the observation after the
    last step travels too (the learner values it with its own parameters)."""

    def __init__(self, cfg: TrainConfig, stepper: Stepper, flat: FlatParams, slot: int,
                 seed: int):
        self.stepper = stepper
        self.bootstrap_obs = algorithm(cfg.algo).bootstrap_obs
        self.collector = RolloutCollector(stepper, actor_critic_of(stepper), cfg.t_max,
                                          record_logp=True)

    def produce(self, tick: Tick) -> Payload:
        ro = self.collector.collect(tick)
        tensors = {"obs": ro.obs, "actions": ro.actions, "logp": ro.logp, "values": ro.values,
                   "rewards": ro.rewards, "terminated": ro.terminated, "dones": ro.dones,
                   "mask": ro.mask, "last_value": ro.next_values[-1]}
        if ro.state0 is not None:
            tensors["h0"], tensors["c0"] = ro.state0[0].numpy(), ro.state0[1].numpy()
        if self.bootstrap_obs:
            tensors["last_obs"] = np.asarray(self.stepper.obs)
        return tensors, {}, ro.steps

    def on_env_steps(self, env_steps: int) -> None:
        pass


APEX_BASE, APEX_ALPHA, APEX_SLOTS = 0.4, 7.0, 8


class TransitionAgent:
    """dqn and qlearn: epsilon-greedy acting, transitions as the learner's replay stores them
    (see learner.replay: T+1 observations per env, episode starts, T transitions)."""

    def __init__(self, cfg: TrainConfig, stepper: Stepper, flat: FlatParams, slot: int,
                 seed: int):
        self.cfg = cfg
        self.stepper = stepper
        self.rng = np.random.default_rng(seed)
        self.apex_eps = (APEX_BASE ** (1 + APEX_ALPHA * (slot % APEX_SLOTS) / (APEX_SLOTS - 1))
                         if cfg.explore.apex_eps else None)
        self.env_steps = 0  # the run's, from the learner's last reply, plus ours since
        self.frame_stack = frame_stack(cfg.env, cfg.env_kwargs)
        t, n = cfg.t_max, stepper.n
        obs = np.asarray(stepper.obs)
        self.obs = np.zeros((t + 1, *obs.shape), dtype=obs.dtype)
        self.first = np.zeros((t + 1, n), dtype=bool)
        self.actions = np.zeros((t, n), dtype=np.int64)
        self.rewards, self.terminated, self.dones, self.mask = (
            np.zeros((t, n), dtype=np.float32) for _ in range(4))
        self.first_now = np.ones(n, dtype=bool)  # the current observations start episodes

    def epsilon(self) -> float:
        if self.apex_eps is not None:
            return self.apex_eps
        e = self.cfg.explore
        frac = min(1.0, self.env_steps / (e.eps_fraction * self.cfg.stop.total_steps))
        return e.eps_start + frac * (e.eps_end - e.eps_start)

    def produce(self, tick: Tick) -> Payload:
        s = self.stepper
        eps = self.epsilon()
        self.obs[0] = s.obs
        self.first[0] = self.first_now
        for t in range(self.cfg.t_max):
            q, _, next_state = s.policy()
            actions = epsilon_greedy(q, eps, self.rng)
            tr = s.advance(actions, next_state)
            self.actions[t] = actions
            self.rewards[t] = tr.reward
            self.terminated[t] = tr.terminated
            self.dones[t] = tr.done
            self.mask[t] = tr.valid
            self.obs[t + 1] = s.obs
            self.first[t + 1] = ~tr.valid  # after a reset step comes an episode's first obs
            if tick is not None:
                tick()
        self.first_now = self.first[-1].copy()
        steps = int(self.mask.sum())
        self.env_steps += steps
        # stacked frames: only the newest travels, the learner's replay rebuilds the stacks
        obs = self.obs if self.frame_stack == 1 else np.ascontiguousarray(self.obs[:, :, -1:])
        tensors = {"obs": obs, "first": self.first, "actions": self.actions,
                   "rewards": self.rewards, "terminated": self.terminated, "dones": self.dones,
                   "mask": self.mask}
        return tensors, {"epsilon": eps}, steps

    def on_env_steps(self, env_steps: int) -> None:
        self.env_steps = max(self.env_steps, env_steps)
