"""A pixel env whose policy must read the image: the tests' stand-in for Pong's ball.

Each step shows a 2x2 dot (gray level 236) on an 84x84 background of gray 87 (Pong's
background and ball), in the left or the right half; action 0 names left, 1 right (+1),
anything else is wrong (-1). Episodes are 20 steps: an agent that reads the image scores +20,
one that settles on one side 0, uniformly random play about -13.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class Dot(gym.Env):
    def __init__(self, length: int = 20):
        self.length = length
        self.observation_space = gym.spaces.Box(0, 255, (1, 84, 84), np.uint8)
        self.action_space = gym.spaces.Discrete(6)
        self.t, self.side = 0, 0

    def _obs(self) -> np.ndarray:
        self.side = int(self.np_random.integers(2))
        obs = np.full((1, 84, 84), 87, np.uint8)
        y = int(self.np_random.integers(10, 74))
        x = int(self.np_random.integers(5, 37)) + 42 * self.side
        obs[0, y:y + 2, x:x + 2] = 236
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        reward = 1.0 if int(action) == self.side else -1.0
        self.t += 1
        return self._obs(), reward, False, self.t >= self.length, {}
