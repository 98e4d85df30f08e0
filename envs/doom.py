"""ViZDoom through its gymnasium wrapper: the ``screen`` (240x320x3) to 84x84 grayscale.

``frame_skip`` (default 4) repeats each action inside ViZDoom; ``frame_stack`` stacks the
last k frames (the reference material's Doom DQN stacks 4).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from envs.wrappers import PixelObservation, stack_or_channel


def register() -> None:
    from vizdoom import gymnasium_wrapper  # noqa: F401  (registers Vizdoom*-v1)


def make(env_id: str, *, training: bool = True, frame_skip: int = 4, frame_stack: int = 0,
         screen_size: int = 84, **kwargs: Any) -> gym.Env:
    register()
    env = gym.make(env_id, frame_skip=frame_skip, **kwargs)
    env = PixelObservation(env, screen_size, key="screen")
    env = gym.wrappers.RecordEpisodeStatistics(env)
    return stack_or_channel(env, frame_stack)
