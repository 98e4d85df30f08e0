"""CartPole with the faults users' envs have: for the env-fault tests.

``Faulty(fault=..., every=K)``: at every K-th step of the process (counted over all copies)
the env raises (``raise``), returns a NaN reward (``nan``) or a NaN observation (``nan_obs``),
or (``hang``) sleeps ``seconds`` once, at the K-th step;
``reset_raises`` makes every reset raise; ``construct_raises`` every construction after the
first of the process (made again after a fault, it cannot be); ``construct_fails`` every one.
``steps_taken`` counts the steps of faulted envs' inner CartPoles, for the tests that check a
failed step is not booked.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

CALLS = {"steps": 0, "made": 0}


class Faulty(gym.Wrapper):
    def __init__(self, fault: str = "raise", every: int = 500, seconds: float = 0.0):
        CALLS["made"] += 1
        if fault == "construct_fails" or (fault == "construct_raises" and CALLS["made"] > 1):
            raise RuntimeError("the simulator licence server is unreachable")
        super().__init__(gym.make("CartPole-v1"))
        self.fault, self.every, self.seconds = fault, every, seconds

    def reset(self, *, seed=None, options=None):
        if self.fault == "reset_raises":
            raise ConnectionError("simulator socket closed\ndetail: port 4000")
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        CALLS["steps"] += 1
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.fault == "hang" and CALLS["steps"] == self.every:
            time.sleep(self.seconds)
        if CALLS["steps"] % self.every == 0 and self.fault != "reset_raises":
            if self.fault in ("raise", "construct_raises"):
                raise ZeroDivisionError("division by zero")
            if self.fault == "nan":
                reward = float("nan")
            if self.fault == "nan_obs":
                obs = np.full_like(obs, np.nan)
        return obs, reward, terminated, truncated, info
