"""Stepping a vector env with a policy: the one loop shared by rollouts and evaluation.

The vector env autoresets in NEXT_STEP mode. After an episode ends at step t (the env returns
its real final observation), step t+1 is a *reset step*: the env ignores the action, returns
the first observation of the next episode, reward 0 and no done flags. That step is not a real
transition (``valid`` is False) and carries no loss. Its forward pass is still useful: it is
the value of the final observation, which bootstraps a truncated episode.

LSTM state is kept through the reset step (so V(final observation) sees the episode's
history) and zeroed after it, so the next episode starts from a zero state.

Actions are stored as the model's head sampled them and given to the env through the model's
``to_env`` (clipped to a Box's bounds, or squashed). With a ``NormDelta`` (a training worker
under --norm-obs or --norm-reward) every observation is added to the worker's statistics and
the rewards handed back are the normalized ones; episode returns stay the env's own.

An env that failed at a step (``envs.wrappers.EnvGuard``: it raised, or returned NaN, and was
made again) says why in ``info["env_error"]``: that step is not a real transition, the
episode it cut is dropped (neither booked nor learned past), and the fault is kept for the
worker's next report (``take_faults``).

An env that puts ``is_success`` in its info (gymnasium-robotics, Mario's flag) has each
episode's success read at the episode's last step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from a3c.nn.models import MASKED, Model, State
from a3c.nn.normalize import NormDelta
from a3c.wire.protocol import Episode


@dataclass
class Transition:
    """One vector step's outcome, arrays of shape [N]."""

    reward: np.ndarray
    terminated: np.ndarray
    done: np.ndarray
    valid: np.ndarray
    ended: np.ndarray  # indices of the envs whose (learning) episode ended at this step
    episodes: list[tuple[int, Episode]]  # whole episodes that ended: (env, episode)


class Stepper:
    """A vector env, its current observations, per-env LSTM state and episode tallies."""

    def __init__(self, venv: gym.vector.VectorEnv, model: Model, seed: int | None,
                 norm: NormDelta | None = None):
        self.venv = venv
        self.model = model
        self.norm = norm
        self.n = venv.num_envs
        self.busy_since: float | None = time.monotonic()  # inside the env's reset or step
        self.obs, _ = venv.reset(seed=seed)
        self.busy_since = None
        if norm is not None:
            norm.observe(self.obs)
        self.state: State = model.initial_state(self.n)
        self.prev_done = np.zeros(self.n, dtype=bool)
        self.ep_return = np.zeros(self.n, dtype=np.float64)
        self.ep_length = np.zeros(self.n, dtype=np.int64)
        self.finished: list[Episode] = []
        self.faults: dict[tuple[int, str], int] = {}  # (env, why) -> count since last taken
        # Family envs report whole episodes in info["episode"] (real scores over whole games,
        # below episodic-life and reward-clipping wrappers); other envs: count the rewards.
        self.info_episodes = venv.metadata.get("episode_stats") == "info"

    def reset_model_state(self) -> None:
        """Zero the LSTM state (new parameters from an unrelated run)."""
        self.state = self.model.initial_state(self.n)

    @torch.inference_mode()
    def policy(self) -> tuple[torch.Tensor, torch.Tensor, State]:
        """Scores [N, P] (logits, or a Gaussian's mean and log-std), values [N] and the next
        LSTM state for the current observations."""
        return self.model.step(torch.from_numpy(np.asarray(self.obs)), self.state)

    def act(self, scores: torch.Tensor, greedy: bool = False) -> np.ndarray:
        """The model's actions for ``scores`` from ``policy``, as stored."""
        return self.model.act(scores, greedy)

    def advance(self, actions: np.ndarray, next_state: State) -> Transition:
        """Step every env with ``actions`` (as stored) and carry the state produced by
        ``policy``."""
        self.busy_since = time.monotonic()
        obs, reward, terminated, truncated, info = self.venv.step(self.model.to_env(actions))
        self.busy_since = None
        valid = ~self.prev_done
        done = terminated | truncated
        reward = np.asarray(reward, dtype=np.float32)
        failed = self._failed(info)
        if failed.size:
            valid[failed] = False
        self.ep_return += reward
        self.ep_length += valid
        ended = np.flatnonzero(done)
        episodes: list[tuple[int, Episode]] = []
        if self.info_episodes:
            if "_episode" in info:
                for i in np.flatnonzero(info["_episode"]):
                    episodes.append((int(i), Episode(float(info["episode"]["r"][i]),
                                                     int(info["episode"]["l"][i]),
                                                     success_of(info, int(i)))))
        else:
            episodes = [(int(i), Episode(float(self.ep_return[i]), int(self.ep_length[i]),
                                         success_of(info, int(i))))
                        for i in ended if i not in failed]
        if ended.size:
            self.ep_return[ended] = 0.0
            self.ep_length[ended] = 0
        self.finished.extend(ep for _, ep in episodes)
        if next_state is not None:
            if self.prev_done.any():
                keep = torch.from_numpy(valid.astype(np.float32)).unsqueeze(-1)
                next_state = (next_state[0] * keep, next_state[1] * keep)
        self.state = next_state
        self.prev_done = done
        self.obs = obs
        if self.norm is not None:
            self.norm.observe(obs)
            reward = self.norm.reward(reward, done, valid)
        return Transition(reward, np.asarray(terminated), done, valid, ended, episodes)

    def _failed(self, info: dict) -> np.ndarray:
        """Indices of the envs whose step failed (their faults counted)."""
        why = info.get("env_error")
        if why is None:
            return np.zeros(0, dtype=np.int64)
        failed = np.flatnonzero(info["_env_error"])
        for i in failed:
            key = (int(i), str(why[i]))
            self.faults[key] = self.faults.get(key, 0) + 1
        return failed

    def take_faults(self) -> list[tuple[int, str, int]]:
        """Env faults since the last call: (env index, why, how many times)."""
        out = [(i, why, n) for (i, why), n in self.faults.items()]
        self.faults = {}
        return out

    def take_finished(self) -> list[Episode]:
        """Episodes finished since the last call."""
        out, self.finished = self.finished, []
        return out


def success_of(info: dict, i: int) -> bool | None:
    """Env ``i``'s ``is_success`` in a vector env's info, if it reported one this step."""
    flags = info.get("is_success")
    if flags is None:
        return None
    mask = info.get("_is_success")
    if mask is not None and not mask[i]:
        return None
    return bool(flags[i])


def epsilon_greedy(q: torch.Tensor, eps: float, rng: np.random.Generator) -> np.ndarray:
    """The best action by ``q`` [N, A], replaced by a uniform one with probability ``eps``
    (uniform over the actions an action mask allows: those not valued MASKED)."""
    best = q.argmax(-1).numpy()
    explore = np.less(rng.random(best.shape[0]), eps)
    if not explore.any():
        return best
    values = q.numpy()
    allowed = values > MASKED / 2
    if allowed.all():
        return np.where(explore, rng.integers(0, q.shape[-1], size=best.shape[0]), best)
    # a uniform draw among each row's allowed actions: the argmax of random keys over them
    keys = np.where(allowed, rng.random(values.shape), -1.0)
    return np.where(explore, keys.argmax(-1), best)
