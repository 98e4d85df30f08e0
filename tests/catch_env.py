"""Catch on Pong's pixels: a test env that needs what Pong needs, in a tenth of the time.

An 84x84 screen of gray 87 (Pong's background). A 2x2 ball (gray 236, Pong's ball) falls from
the top, 3 rows a step, drifting 2 columns a step and bouncing off the side walls; a paddle of
8x2 pixels (gray 147) on the bottom row moves 3 columns a step. Pong's six actions: 2 and 4
move right, 3 and 5 move left, 0 and 1 stay. Catching the ball scores +1, missing it -1, and
each step in between 0: the action that decides a point comes up to 26 steps before its
reward, as in Pong. A game is ``balls`` drops (10: +10 best, about -7.5 for random play).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

SIZE, BALL, PADDLE, FALL, DRIFT, SPEED = 84, 2, 8, 3, 2, 3
BACKGROUND, BALL_GRAY, PADDLE_GRAY = 87, 236, 147
MOVES = (0, 0, 1, -1, 1, -1)  # per action: paddle direction


class Catch(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, balls: int = 10, pong_frame: bool = False):
        self.balls = balls
        self.pong_frame = pong_frame
        # the rows the ball falls through, and the paddle's row
        self.top, self.bottom = (16, 76) if pong_frame else (0, SIZE - 2)
        self.score = [0, 0]
        self.observation_space = gym.spaces.Box(0, 255, (1, SIZE, SIZE), np.uint8)
        self.action_space = gym.spaces.Discrete(len(MOVES))
        self.left = self.drops = 0
        self.x = self.y = self.dx = 0

    def _serve(self) -> None:
        self.y = self.top
        self.x = int(self.np_random.integers(0, SIZE - BALL + 1))
        self.dx = DRIFT * (1 if self.np_random.random() < 0.5 else -1)

    def _obs(self) -> np.ndarray:
        obs = np.full((1, SIZE, SIZE), BACKGROUND, np.uint8)
        if self.pong_frame:
            obs[0, 12:16] = BALL_GRAY
            obs[0, 78:82] = BALL_GRAY
            for side, points in enumerate(self.score):
                for k in range(points):
                    x = 4 + 42 * side + 3 * k
                    obs[0, 2:9, x:x + 2] = PADDLE_GRAY
        obs[0, self.bottom:self.bottom + 2, self.left:self.left + PADDLE] = PADDLE_GRAY
        obs[0, self.y:self.y + BALL, self.x:self.x + BALL] = BALL_GRAY
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.left = int(self.np_random.integers(0, SIZE - PADDLE + 1))
        self.drops = 0
        self.score = [0, 0]
        self._serve()
        return self._obs(), {}

    def step(self, action):
        self.left = int(np.clip(self.left + SPEED * MOVES[int(action)], 0, SIZE - PADDLE))
        self.x += self.dx
        if not 0 <= self.x <= SIZE - BALL:  # bounce off a side wall
            self.dx = -self.dx
            self.x = int(np.clip(self.x, 0, SIZE - BALL))
        self.y += FALL
        reward = 0.0
        if self.y >= self.bottom - BALL:  # the ball reached the paddle's row
            caught = self.left - BALL < self.x < self.left + PADDLE
            reward = 1.0 if caught else -1.0
            self.score[0 if caught else 1] += 1
            self.drops += 1
            self._serve()
        return self._obs(), reward, self.drops >= self.balls, False, {}
