"""The catch-all family: any registered gymnasium id, made as it is (CartPole-v1, ...)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from envs.families import Family, register_family


def make(spec: str, *, training: bool = True, **kwargs: Any) -> gym.Env:
    return gym.make(spec, **kwargs)


FAMILY = register_family(Family(
    "gym", "registered gymnasium ids, as they are", ("CartPole-v1", "FrozenLake-v1",
                                                      "LunarLander-v3"),
    lambda spec: True, make, modules=("gymnasium",), register_ids=lambda: None,
    native_vector=True, priority=100,
    reward_ranges={"CartPole-v0": (1.0, 1.0), "CartPole-v1": (1.0, 1.0),
                   "Acrobot-v1": (-1.0, 0.0), "MountainCar-v0": (-1.0, 0.0),
                   "Pendulum-v1": (-16.2736044, 0.0),
                   # the action (clipped to [-1, 1] before the env sees it) costs 0.1 a^2
                   "MountainCarContinuous-v0": (-0.1, 100.0), "FrozenLake-v1": (0.0, 1.0),
                   "FrozenLake8x8-v1": (0.0, 1.0), "CliffWalking-v1": (-100.0, -1.0),
                   "Taxi-v3": (-10.0, 20.0), "Taxi-v4": (-10.0, 20.0)}))
