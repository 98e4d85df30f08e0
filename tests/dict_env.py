"""A task that needs a structured observation and an action mask: for the Dict/Tuple tests.

Each step shows a target (one of 4) and two noise values; action == target earns +1. Two of
the four actions (never the target) are forbidden by the step's action mask; a forbidden
action costs -10 and ends the episode, so a training episode with a negative return took a
masked action. 10 steps an episode: reading the target scores 10, respecting the mask
without reading it about 5.

``structure``: ``dict`` ({"target", "noise", "action_mask"}), ``nested`` ({"task": {"target",
"noise"}, "action_mask"}), ``tuple`` ((target, noise), the mask from an ``action_masks()``
method, sb3-contrib's convention).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

N = 4


class Pick(gym.Env):
    def __init__(self, structure: str = "dict", length: int = 10):
        self.structure, self.length = structure, length
        target, noise = gym.spaces.Discrete(N), gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        mask = gym.spaces.MultiBinary(N)
        self.observation_space = {
            "dict": gym.spaces.Dict({"target": target, "noise": noise, "action_mask": mask}),
            "nested": gym.spaces.Dict({"task": gym.spaces.Dict({"target": target,
                                                                "noise": noise}),
                                       "action_mask": mask}),
            "tuple": gym.spaces.Tuple((target, noise)),
        }[structure]
        self.action_space = gym.spaces.Discrete(N)

    def _draw(self):
        self.target = int(self.np_random.integers(N))
        others = [a for a in range(N) if a != self.target]
        self.mask = np.ones(N, np.int8)
        self.mask[self.np_random.choice(others, 2, replace=False)] = 0
        noise = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        if self.structure == "dict":
            return {"target": self.target, "noise": noise, "action_mask": self.mask.copy()}
        if self.structure == "nested":
            return {"task": {"target": self.target, "noise": noise},
                    "action_mask": self.mask.copy()}
        return (self.target, noise)

    def action_masks(self):
        if self.structure != "tuple":
            raise AttributeError("the mask is in the observation")
        return self.mask.copy()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._draw(), {}

    def step(self, action):
        action = int(action)
        if not self.mask[action]:
            return self._draw(), -10.0, True, False, {"masked": True}
        reward = 1.0 if action == self.target else 0.0
        self.t += 1
        return self._draw(), reward, False, self.t >= self.length, {}
