"""ViZDoom through its gymnasium wrapper: the ``screen`` (240x320x3) to 84x84 grayscale.

``frame_skip`` (default 4) repeats each action inside ViZDoom; ``frame_stack`` stacks the
last k frames (the reference material's Doom DQN stacks 4). For training, rewards are scaled
by ``reward_scale``; its default depends on the scenario (``reward_scale_for``): 0.01 where
the scenario pays in hundreds or per tic (a kill in Basic is worth about 1, not 101; Health
Gathering's +1 a tic and -100 at death become 0.04 a step and -1), 1.0 where it pays about
one a kill or a goal (Defend the Center's +1 a kill and -1 at death), as Sample Factory's
scenario table scales Basic, Deadly Corridor and Defend the Center. Episode statistics keep
the game's own rewards. None of the bundled scenarios draws the HUD (``render_hud = false``):
there is no score to crop.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from envs.families import Family, register_family
from envs.wrappers import pixel_pipeline

# the bundled scenario configs whose rewards run in the hundreds or by the tic
_HUNDREDS = {"basic.cfg", "basic_audio.cfg", "basic_notifications.cfg", "simpler_basic.cfg",
             "rocket_basic.cfg", "learning.cfg", "deadly_corridor.cfg", "health_gathering.cfg",
             "health_gathering_supreme.cfg", "take_cover.cfg"}


def register() -> None:
    from vizdoom import gymnasium_wrapper  # noqa: F401  (registers Vizdoom*-v1)


def reward_scale_for(env_id: str) -> float:
    """The training reward scale of a registered scenario: 0.01 for those in ``_HUNDREDS``,
    else 1.0 (a scenario config of the user's own pays as they wrote it)."""
    register()
    cfg = gym.spec(env_id).kwargs.get("scenario_config_file", "")
    return 0.01 if str(cfg).rsplit("/", 1)[-1] in _HUNDREDS else 1.0


def make(env_id: str, *, training: bool = True, frame_skip: int = 4, frame_stack: int = 0,
         screen_size: int = 84, reward_scale: float | None = None, **kwargs: Any) -> gym.Env:
    register()
    scale = reward_scale_for(env_id) if reward_scale is None else reward_scale
    env = gym.make(env_id, frame_skip=frame_skip, **kwargs)
    return pixel_pipeline(env, training=training, screen_size=screen_size,
                          reward_scale=scale, frame_stack=frame_stack, key="screen")


FAMILY = register_family(Family(
    "doom", "ViZDoom scenarios", ("VizdoomBasic-v1", "VizdoomDefendCenter-v1"),
    lambda spec: spec.startswith("Vizdoom"), make, extra="doom", modules=("vizdoom",),
    register_ids=register, pixel=True, records_episodes=True))
