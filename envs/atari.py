"""Atari through ale-py with DeepMind's preprocessing, from gymnasium's own wrappers.

No-op starts (up to 30), frame skip 4 with a max over the last two frames, 84x84 grayscale
(``AtariPreprocessing``); for training only, end of life = end of episode (``EpisodicLife``)
and rewards clipped to [-1, 1] (``ClipReward``); FIRE after resets where the game needs it;
optionally the last k frames stacked (``frame_stack``, beside or instead of the LSTM).

``crop``: keep only rows [top, bottom) of the 210-row screen, resized to 84x84 (the screen is
resized to 84 wide and as tall as makes the band 84 rows, as the DQN paper's 110x84 with its
84x84 crop). ``"auto"`` (the default) crops the games listed in ``CROPS`` to their playing
field, as the A3C reference code (pytorch-a3c, universe-starter-agent) crops Pong's rows 34
to 194 (here to 193, so that no blended row of the bottom bar remains): the score and the
white bars above and below the field never move, and static bright areas stall the
actor-critic (tests/catch_env.py shows it on a small game).
Episode statistics are recorded below the training-only wrappers, so returns are the game's
real scores over whole games.
"""

from __future__ import annotations

import re
from typing import Any

import gymnasium as gym
import numpy as np

from envs.families import Family, register_family
from envs.wrappers import EpisodicLife, FireReset, crop_band, crop_rows, opencv, stack_or_channel

SCREEN_ROWS = 210
# The playing field's rows [top, bottom) of the 210-row screen, per game
CROPS = {"Pong": (34, 193)}


def game_of(env_id: str) -> str:
    """``Pong`` for ``PongNoFrameskip-v4``, ``ALE/Pong-v5``, ``PongDeterministic-v4``."""
    name = env_id.removeprefix("ALE/")
    return re.split(r"NoFrameskip|Deterministic|-v\d", name)[0]


def resolve_crop(env_id: str, crop: Any) -> tuple[int, int] | None:
    """The rows to keep: ``"auto"`` (per ``CROPS``), ``None``/``False`` (the whole screen) or
    ``[top, bottom]``."""
    return crop_band(crop, CROPS.get(game_of(env_id)), SCREEN_ROWS)


def crop_resize(rows: tuple[int, int], screen_size: int) -> tuple[int, int]:
    """How rows [top, bottom) of the screen become ``screen_size`` rows: the screen is resized
    to ``screen_size`` wide and (returned) ``height`` tall, and rows [first, first +
    screen_size) of that are kept; returns (height, first)."""
    top, bottom = rows
    height = round(screen_size * SCREEN_ROWS / (bottom - top))
    return height, round(top * height / SCREEN_ROWS)


class ScreenShape(gym.Wrapper):
    """An ALE env made with ``obs_type="ram"``, as ``AtariPreprocessing`` needs to see it.

    That wrapper reads the frames it pools from the emulator itself (``ale.getScreenGrayscale``)
    and takes from the env below only its observation space's shape, for its buffers; what the
    env below returns each emulated frame is dropped. By default ale-py's ids copy the 210x160x3
    RGB screen into that observation; the emulator's 128 bytes of RAM cost almost nothing. Measured
    (2026-12-19, one core, Pong with this family's preprocessing, 5 alternating runs of 5,000
    agent steps): 8,009 against 6,495 frames/s (median), the same frames."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        rows, cols = env.unwrapped.ale.getScreenDims()  # type: ignore[attr-defined]
        self.observation_space = gym.spaces.Box(0, 255, (rows, cols), np.uint8)


def register() -> None:
    import ale_py  # an optional extra (atari): imported when the family is used

    gym.register_envs(ale_py)


def make(env_id: str, *, training: bool = True, frame_stack: int = 0, noop_max: int = 30,
         frame_skip: int = 4, screen_size: int = 84, episodic_life: bool = True,
         clip_rewards: bool = True, crop: Any = "auto", **ale_kwargs: Any) -> gym.Env:
    register()
    opencv()  # AtariPreprocessing resizes with OpenCV: one thread per process
    rows = resolve_crop(env_id, crop)
    spec = gym.spec(env_id)
    if spec.kwargs.get("frameskip", 1) != 1:  # ALE/*-v5 skip frames themselves: skip here
        ale_kwargs.setdefault("frameskip", 1)
    ale_kwargs.setdefault("obs_type", "ram")  # see ScreenShape
    env = gym.make(env_id, **ale_kwargs)
    if ale_kwargs["obs_type"] == "ram":
        env = ScreenShape(env)
    size: int | tuple[int, int] = screen_size
    if rows is not None:  # resize so the band is screen_size rows, then keep only the band
        height, first = crop_resize(rows, screen_size)
        size = (screen_size, height)  # (width, height)
    env = gym.wrappers.AtariPreprocessing(env, noop_max=noop_max, frame_skip=frame_skip,
                                          screen_size=size)
    if rows is not None:
        env = crop_rows(env, first, first + screen_size)
    env = gym.wrappers.RecordEpisodeStatistics(env)
    if training and episodic_life:
        env = EpisodicLife(env)
    meanings = env.unwrapped.get_action_meanings()  # type: ignore[attr-defined]
    if len(meanings) >= 3 and meanings[1] == "FIRE":
        env = FireReset(env)
    if training and clip_rewards:
        env = gym.wrappers.ClipReward(env, -1.0, 1.0)
    return stack_or_channel(env, frame_stack)


FAMILY = register_family(Family(
    "atari", "Atari 2600 via ale-py, DeepMind preprocessing",
    ("PongNoFrameskip-v4", "ALE/Pong-v5", "ALE/Breakout-v5"),
    lambda spec: spec.startswith("ALE/") or "NoFrameskip" in spec, make, extra="atari",
    modules=("ale_py",), register_ids=register, pixel=True, records_episodes=True))
