"""ViZDoom through its gymnasium wrapper: the ``screen`` (240x320x3) to 84x84 grayscale.

``frame_skip`` (default 4) repeats each action inside ViZDoom; ``frame_stack`` stacks the
last k frames (the reference material's Doom DQN stacks 4); for training, rewards are scaled
by ``reward_scale`` (0.01: a kill in Basic is worth about 1, not 101). Episode statistics
keep the game's own rewards.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from envs.families import Family, register_family
from envs.wrappers import pixel_pipeline


def register() -> None:
    from vizdoom import gymnasium_wrapper  # noqa: F401  (registers Vizdoom*-v1)


def make(env_id: str, *, training: bool = True, frame_skip: int = 4, frame_stack: int = 0,
         screen_size: int = 84, reward_scale: float = 0.01, **kwargs: Any) -> gym.Env:
    register()
    env = gym.make(env_id, frame_skip=frame_skip, **kwargs)
    return pixel_pipeline(env, training=training, screen_size=screen_size,
                          reward_scale=reward_scale, frame_stack=frame_stack, key="screen")


FAMILY = register_family(Family(
    "doom", "ViZDoom scenarios", ("VizdoomBasic-v1", "VizdoomDefendCenter-v1"),
    lambda spec: spec.startswith("Vizdoom"), make, extra="doom", modules=("vizdoom",),
    register_ids=register, pixel=True, records_episodes=True,
    # ViZDoom's scenarios are short and easy next to Atari: explore over 50k steps, not 1M,
    # and learn from 4 sampled transitions per env step (the CPU learner bounds the rate)
    presets={"dqn": {"total_steps": 500_000, "learning_starts": 5_000, "replay_ratio": 4.0,
                     "target_update": 500}}))
