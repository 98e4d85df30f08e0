"""Toy envs with MultiDiscrete and MultiBinary actions, for the learning tests: each step shows
targets, and the reward counts the components of the action that hit them.

``MultiTarget``: two targets of 3 values each shown one-hot (6 inputs); MultiDiscrete([3, 3])
actions; reward 1 per matching component. ``CopyBits``: 4 bits shown; MultiBinary(4) actions;
reward 0.25 per bit copied. Episodes are 8 steps; a solved policy earns 16 (MultiTarget) or 8
(CopyBits), uniformly random actions 5.3 and 4.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

LENGTH = 8


class _Targets(gym.Env):
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.target = self._draw()
        return self._obs(), {}

    def step(self, action):
        reward = self._reward(np.asarray(action))
        self.t += 1
        self.target = self._draw()
        return self._obs(), reward, False, self.t >= LENGTH, {}


class MultiTarget(_Targets):
    def __init__(self):
        self.observation_space = gym.spaces.Box(0, 1, (6,), np.float32)
        self.action_space = gym.spaces.MultiDiscrete([3, 3])

    def _draw(self):
        return self.np_random.integers(0, 3, size=2)

    def _obs(self):
        obs = np.zeros(6, np.float32)
        obs[self.target[0]] = obs[3 + self.target[1]] = 1.0
        return obs

    def _reward(self, action):
        return float((action == self.target).sum())


class CopyBits(_Targets):
    def __init__(self):
        self.observation_space = gym.spaces.Box(0, 1, (4,), np.float32)
        self.action_space = gym.spaces.MultiBinary(4)

    def _draw(self):
        return self.np_random.integers(0, 2, size=4)

    def _obs(self):
        return self.target.astype(np.float32)

    def _reward(self, action):
        return 0.25 * float((action == self.target).sum())
