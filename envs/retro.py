"""stable-retro games, headless, with the reference material's wrappers.

``retro:GAME`` (e.g. ``retro:Airstriker-Genesis-v0``, which ships with its ROM, or
``retro:SonicTheHedgehog-Genesis-v0`` with a ROM imported by ``python -m stable_retro.import
DIR``). Wrappers: a Discretizer over button combinations (Sonic's set for Sonic games, a
shooter's set otherwise, or ``combos=[[...], ...]``), AllowBacktracking (on by default for
Sonic), reward scaling (``reward_scale``, 0.01 for Sonic as in the reference material), frame
skip 4 with a max over the last two frames, 84x84 grayscale. stable-retro allows one emulator
per process: vector envs of retro games run each copy in its own process.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from a3c.errors import UserError
from envs.families import Family, prefixed, register_family
from envs.wrappers import AllowBacktracking, Discretizer, pixel_pipeline

SONIC_COMBOS = [["LEFT"], ["RIGHT"], ["LEFT", "DOWN"], ["RIGHT", "DOWN"], ["DOWN"],
                ["DOWN", "B"], ["B"]]
SHOOTER_COMBOS = [[], ["LEFT"], ["RIGHT"], ["B"], ["LEFT", "B"], ["RIGHT", "B"], ["UP"],
                  ["DOWN"]]


def make(spec: str, *, training: bool = True, combos: list[list[str]] | None = None,
         allow_backtracking: bool | None = None, reward_scale: float | None = None,
         frame_skip: int = 4, frame_stack: int = 0, screen_size: int = 84,
         state: str | None = None, max_episode_steps: int = 4500,
         render_mode: str | None = None) -> gym.Env:
    import stable_retro  # an optional extra (retro): imported when the family is used

    game = spec.partition(":")[2]
    sonic = game.startswith("SonicTheHedgehog")
    if game not in stable_retro.data.list_games():
        raise UserError(f"retro: unknown game {game!r} (stable_retro.data.list_games() has "
                        "them all)")
    try:
        kwargs: dict[str, Any] = {"render_mode": render_mode}  # None: headless
        if state is not None:
            kwargs["state"] = state
        env = stable_retro.make(game, **kwargs)
    except FileNotFoundError:
        raise UserError(f"retro: no ROM for {game}. stable-retro ships only Airstriker-Genesis; "
                        "import your own ROM with: python -m stable_retro.import DIR_WITH_ROMS"
                        ) from None
    env = Discretizer(env, env.unwrapped.buttons,
                      combos or (SONIC_COMBOS if sonic else SHOOTER_COMBOS))
    if allow_backtracking if allow_backtracking is not None else sonic:
        env = AllowBacktracking(env)
    scale = reward_scale if reward_scale is not None else (0.01 if sonic else 1.0)
    return pixel_pipeline(env, training=training, frame_skip=frame_skip,
                          screen_size=screen_size, reward_scale=scale, frame_stack=frame_stack,
                          max_episode_steps=max_episode_steps)


# stable-retro allows one emulator per process: each copy of a vector env gets its own
FAMILY = register_family(Family(
    "retro", "stable-retro console games", ("retro:Airstriker-Genesis-v0",
                                            "retro:SonicTheHedgehog-Genesis-v0"),
    prefixed("retro"), make, extra="retro", modules=("stable_retro",), pixel=True,
    one_per_process=True, records_episodes=True))
