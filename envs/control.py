"""Continuous control: gymnasium's MuJoCo robots and its Box2D envs, each its own family so that
a missing extra is one line naming it (``pip install 'a3c-zmq[mujoco]'``), not a traceback.

MuJoCo (``gymnasium[mujoco]``): HalfCheetah, Hopper, Walker2d, Ant, Humanoid, Swimmer,
InvertedPendulum, ... (v4, v5), vector observations and Box actions, made as they are.
Box2D (``gymnasium[box2d]``): LunarLander (discrete) and LunarLanderContinuous, BipedalWalker,
and CarRacing, whose 96x96 RGB frames go through the pixel pipeline (84x84 gray, 2 frames
skipped and, by default, 2 stacked, as rl-baselines3-zoo's CarRacing settings).
"""

from __future__ import annotations

import re
from typing import Any

import gymnasium as gym

from envs.families import Family, register_family
from envs.wrappers import pixel_pipeline

MUJOCO = ("Ant", "HalfCheetah", "Hopper", "Humanoid", "HumanoidStandup",
          "InvertedDoublePendulum", "InvertedPendulum", "Pusher", "Reacher", "Swimmer",
          "Walker2d")
BOX2D = ("LunarLander", "LunarLanderContinuous", "BipedalWalker", "BipedalWalkerHardcore",
         "CarRacing")


def _named(names: tuple[str, ...]) -> re.Pattern[str]:
    return re.compile(rf"^({'|'.join(names)})-v\d+$")


_MUJOCO, _BOX2D = _named(MUJOCO), _named(BOX2D)


def make_mujoco(spec: str, *, training: bool = True, **kwargs: Any) -> gym.Env:
    return gym.make(spec, **kwargs)


def make_box2d(spec: str, *, training: bool = True, frame_skip: int = 2, frame_stack: int = 2,
               **kwargs: Any) -> gym.Env:
    env = gym.make(spec, **kwargs)
    if spec.startswith("CarRacing"):
        return pixel_pipeline(env, training=training, frame_skip=frame_skip,
                              frame_stack=frame_stack)
    return env


MUJOCO_FAMILY = register_family(Family(
    "mujoco", "MuJoCo robots (continuous control)", ("HalfCheetah-v5", "Hopper-v5"),
    lambda spec: bool(_MUJOCO.match(spec)), make_mujoco, extra="mujoco", modules=("mujoco",),
    register_ids=lambda: None, native_vector=True, priority=40))

BOX2D_FAMILY = register_family(Family(
    "box2d", "Box2D: LunarLander(Continuous), BipedalWalker, CarRacing (pixels)",
    ("LunarLander-v3", "LunarLanderContinuous-v3"), lambda spec: bool(_BOX2D.match(spec)),
    make_box2d, extra="box2d", modules=("Box2D",), register_ids=lambda: None,
    native_vector=True, priority=40))
