"""ViZDoom through its gymnasium wrapper: the ``screen`` (240x320x3) to 84x84 grayscale.

``frame_skip`` (default 4) repeats each action inside ViZDoom; ``frame_stack`` stacks the
last k frames (the reference material's Doom DQN stacks 4); for training, rewards are scaled
by ``reward_scale`` (0.01: a kill in Basic is worth about 1, not 101). Episode statistics
keep the game's own rewards.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from envs.wrappers import PixelObservation, stack_or_channel


def register() -> None:
    from vizdoom import gymnasium_wrapper  # noqa: F401  (registers Vizdoom*-v1)


def make(env_id: str, *, training: bool = True, frame_skip: int = 4, frame_stack: int = 0,
         screen_size: int = 84, reward_scale: float = 0.01, **kwargs: Any) -> gym.Env:
    register()
    env = gym.make(env_id, frame_skip=frame_skip, **kwargs)
    env = PixelObservation(env, screen_size, key="screen")
    env = gym.wrappers.RecordEpisodeStatistics(env)
    if training and reward_scale != 1:
        env = gym.wrappers.TransformReward(env, lambda r: float(r) * reward_scale)
    return stack_or_channel(env, frame_stack)
