"""MinAtar (10x10xC boolean channels) as [C, 10, 10] uint8 frames of 0 and 1."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from envs.families import Family, register_family


def register() -> None:
    import minatar.gym  # an optional extra (minatar): imported when the family is used

    if "MinAtar/Breakout-v1" not in gym.registry:
        minatar.gym.register_envs()


def make(env_id: str, *, training: bool = True, **kwargs: Any) -> gym.Env:
    register()
    env = gym.make(env_id, **kwargs)
    h, w, c = env.observation_space.shape  # type: ignore[misc]
    space = gym.spaces.Box(0, 1, (c, h, w), dtype=np.uint8)
    env = gym.wrappers.TransformObservation(
        env, lambda o: np.ascontiguousarray(np.moveaxis(o, -1, 0), dtype=np.uint8), space)
    return gym.wrappers.RecordEpisodeStatistics(env)


FAMILY = register_family(Family(
    "minatar", "MinAtar miniature Atari games",
    ("MinAtar/Breakout-v1", "MinAtar/SpaceInvaders-v1"),
    lambda spec: spec.startswith("MinAtar/"), make, extra="minatar", modules=("minatar",),
    register_ids=register, records_episodes=True))
