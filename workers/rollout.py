"""Collecting fixed-length rollouts over a vector env (see ``a3c.acting.stepper`` for the rules)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from a3c.acting.stepper import Stepper
from a3c.nn.models import ActorCritic, State


@dataclass
class Rollout:
    """T steps of N envs; see ``a3c.losses`` for what each array means."""

    obs: np.ndarray  # [T, N, *obs_shape]
    actions: np.ndarray  # [T, N, *action_shape] as the head stores them (int64 or float32)
    rewards: np.ndarray  # [T, N] float32
    values: np.ndarray  # [T, N] float32
    next_values: np.ndarray  # [T, N] float32
    terminated: np.ndarray  # [T, N] float32
    dones: np.ndarray  # [T, N] float32
    mask: np.ndarray  # [T, N] float32: 1 for real transitions, 0 for reset steps
    state0: State  # LSTM state input to step 0 (detached)
    steps: int  # real transitions in this rollout
    logp: np.ndarray  # [T, N] float32: log pi(a|s) of the behaviour policy (PPO)
    # with keep_graph: the acting pass's scores [T, N, P] and values [T, N], autograd graph
    # and all, which equal the unrolled pass's (the parameters did not change in between)
    graph: tuple[torch.Tensor, torch.Tensor] | None = None


class RolloutCollector:
    """Fills preallocated buffers from a Stepper, ``t_max`` steps at a time."""

    def __init__(self, stepper: Stepper, model: ActorCritic, t_max: int,
                 record_logp: bool = False, keep_graph: bool = False):
        self.stepper = stepper
        self.model = model
        self.head = model.policy
        self.t_max = t_max
        self.record_logp = record_logp  # PPO needs the behaviour log-probabilities
        # A3C's gradient from the acting pass: no second forward pass over the rollout
        self.keep_graph = keep_graph
        n = stepper.n
        obs = np.asarray(stepper.obs)
        self.obs = np.zeros((t_max, *obs.shape), dtype=obs.dtype)
        spec = self.head.spec
        self.actions = np.zeros((t_max, n, *spec.shape), dtype=spec.dtype)
        shape = (t_max, n)
        (self.rewards, self.values, self.next_values, self.terminated, self.dones, self.mask,
         self.logp) = (np.zeros(shape, dtype=np.float32) for _ in range(7))

    def collect(self, tick: Callable[[], None] | None = None) -> Rollout:
        """One rollout; ``tick`` runs after every step (heartbeats during long rollouts)."""
        s = self.stepper
        if s.state is not None:  # the last rollout's graph ends here
            s.state = (s.state[0].detach(), s.state[1].detach())
        state0 = None if s.state is None else (s.state[0].clone(), s.state[1].clone())
        graph: tuple[list[torch.Tensor], list[torch.Tensor]] = ([], [])
        for t in range(self.t_max):
            self.obs[t] = s.obs
            if self.keep_graph:
                # from the buffer, not the env's array: autograd may keep the input for
                # the backward pass, and a vector env may reuse its array at the next step
                scores, value, next_state = self.model.step(torch.from_numpy(self.obs[t]),
                                                            s.state)
                graph[0].append(scores)
                graph[1].append(value)
                scores, value = scores.detach(), value.detach()
            else:
                scores, value, next_state = s.policy()
            actions = s.act(scores)
            self.actions[t] = actions
            if self.record_logp:
                with torch.inference_mode():
                    self.logp[t] = self.head.log_prob(scores, torch.from_numpy(actions)).numpy()
            self.values[t] = value.numpy()
            tr = s.advance(actions, next_state)
            self.rewards[t] = tr.reward
            self.terminated[t] = tr.terminated
            self.dones[t] = tr.done
            self.mask[t] = tr.valid
            if tick is not None:
                tick()
        _, last_value, _ = s.policy()
        # Inside an episode the next value is the next step's value; where an episode ended
        # the next step is the reset step, whose value is V(final observation): the same slot.
        self.next_values[:-1] = self.values[1:]
        self.next_values[-1] = last_value.numpy()
        return Rollout(self.obs, self.actions, self.rewards, self.values, self.next_values,
                       self.terminated, self.dones, self.mask, state0, int(self.mask.sum()),
                       self.logp,
                       (torch.stack(graph[0]), torch.stack(graph[1])) if self.keep_graph
                       else None)
