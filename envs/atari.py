"""Atari through ale-py with DeepMind's preprocessing, from gymnasium's own wrappers.

No-op starts (up to 30), frame skip 4 with a max over the last two frames, 84x84 grayscale
(``AtariPreprocessing``); for training only, end of life = end of episode (``EpisodicLife``)
and rewards clipped to [-1, 1] (``ClipReward``); FIRE after resets where the game needs it;
optionally the last k frames stacked (``frame_stack``, beside or instead of the LSTM).
Episode statistics are recorded below the training-only wrappers, so returns are the game's
real scores over whole games.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from envs.wrappers import EpisodicLife, FireReset, stack_or_channel


def register() -> None:
    import ale_py

    gym.register_envs(ale_py)


def make(env_id: str, *, training: bool = True, frame_stack: int = 0, noop_max: int = 30,
         frame_skip: int = 4, screen_size: int = 84, episodic_life: bool = True,
         clip_rewards: bool = True, **ale_kwargs: Any) -> gym.Env:
    register()
    spec = gym.spec(env_id)
    if spec.kwargs.get("frameskip", 1) != 1:  # ALE/*-v5 skip frames themselves: skip here
        ale_kwargs.setdefault("frameskip", 1)
    env = gym.make(env_id, **ale_kwargs)
    env = gym.wrappers.AtariPreprocessing(env, noop_max=noop_max, frame_skip=frame_skip,
                                          screen_size=screen_size)
    env = gym.wrappers.RecordEpisodeStatistics(env)
    if training and episodic_life:
        env = EpisodicLife(env)
    meanings = env.unwrapped.get_action_meanings()  # type: ignore[attr-defined]
    if len(meanings) >= 3 and meanings[1] == "FIRE":
        env = FireReset(env)
    if training and clip_rewards:
        env = gym.wrappers.ClipReward(env, -1.0, 1.0)
    return stack_or_channel(env, frame_stack)
