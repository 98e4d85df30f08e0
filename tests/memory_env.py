"""Tasks that only a policy with memory solves: what shows that ``--lstm`` carries state.

In each, the observation of the step whose action is judged holds nothing about the right
answer; it was shown earlier in the episode. The best a memoryless policy can do is stated per
task, so a test or a benchmark can tell memory from luck. Every episode's return is 1 for a
right answer and 0 otherwise (the T-maze: 0 also for running out of time). The judged step's
info says whether the answer was right (``is_success``); the T-maze's timeout says nothing.

- ``Recall``: a cue (one of ``cues``) shown once, then ``delay`` blank steps, then a query:
  the action must name the cue. Memoryless best: 1 / cues.
- ``TMaze``: the cue (up or down) is shown at the start of a corridor ``length`` cells long;
  at its end, up or down must match the cue. Memoryless best: 1/2.
- ``Count``: ``length`` steps each show one of two symbols at random; then a query: the
  action must be how many of the first symbol were shown (0 to ``length``). Memoryless best:
  the most likely count, C(length, length // 2) / 2^length (6/16 for length 4).
"""

from __future__ import annotations

from math import comb

import gymnasium as gym
import numpy as np


class _Memory(gym.Env):
    """A vector-observation episode with one judged action at its end."""

    metadata = {"render_modes": []}
    memoryless_best = 0.0

    def __init__(self, width: int, actions: int):
        self.observation_space = gym.spaces.Box(0.0, 1.0, (width,), np.float32)
        self.action_space = gym.spaces.Discrete(actions)
        self.t = 0

    def _blank(self) -> np.ndarray:
        return np.zeros(self.observation_space.shape, np.float32)


class Recall(_Memory):
    """Observation: one-hot cue (at step 0 only), then a query flag (the last step)."""

    def __init__(self, cues: int = 4, delay: int = 5):
        super().__init__(cues + 1, cues)
        self.cues, self.delay = cues, delay
        self.memoryless_best = 1.0 / cues
        self.cue = 0

    def _obs(self) -> np.ndarray:
        obs = self._blank()
        if self.t == 0:
            obs[self.cue] = 1.0
        elif self.t == self.delay + 1:
            obs[-1] = 1.0
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.cue = int(self.np_random.integers(self.cues))
        return self._obs(), {}

    def step(self, action):
        if self.t == self.delay + 1:
            right = int(action) == self.cue
            return self._blank(), float(right), True, False, {"is_success": right}
        self.t += 1
        return self._obs(), 0.0, False, False, {}


class TMaze(_Memory):
    """Observation: [cue up, cue down, in the corridor, at the junction]. Actions: 0 forward,
    1 up, 2 down (up and down in the corridor, and forward at the junction, stay put). The
    episode ends at a turn at the junction, or after 3 x length steps."""

    memoryless_best = 0.5

    def __init__(self, length: int = 6):
        super().__init__(4, 3)
        self.length = length
        self.pos = self.cue = 0

    def _obs(self) -> np.ndarray:
        obs = self._blank()
        if self.pos == 0:
            obs[self.cue] = 1.0
        elif self.pos < self.length:
            obs[2] = 1.0
        else:
            obs[3] = 1.0
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = self.pos = 0
        self.cue = int(self.np_random.integers(2))
        return self._obs(), {}

    def step(self, action):
        action = int(action)
        self.t += 1
        if self.pos == self.length and action in (1, 2):
            right = action - 1 == self.cue
            return self._blank(), float(right), True, False, {"is_success": right}
        if action == 0 and self.pos < self.length:
            self.pos += 1
        return self._obs(), 0.0, False, self.t >= 3 * self.length, {}


class Count(_Memory):
    """Observation: [first symbol, second symbol, query]. Actions: the count, 0..length."""

    def __init__(self, length: int = 4):
        super().__init__(3, length + 1)
        self.length = length
        self.memoryless_best = comb(length, length // 2) / 2 ** length
        self.symbols = np.zeros(length, np.int64)

    def _obs(self) -> np.ndarray:
        obs = self._blank()
        obs[2 if self.t == self.length else int(self.symbols[self.t])] = 1.0
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.symbols = self.np_random.integers(2, size=self.length)
        return self._obs(), {}

    def step(self, action):
        if self.t == self.length:
            right = int(action) == int((self.symbols == 0).sum())
            return self._blank(), float(right), True, False, {}
        self.t += 1
        return self._obs(), 0.0, False, False, {}


def short_recall() -> Recall:
    """Recall of 2 cues over 2 blank steps: a memory task solved in seconds."""
    return Recall(cues=2, delay=2)
