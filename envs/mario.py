"""Super Mario Bros. (gym-super-mario-bros 7.4 on nes-py 8) adapted to gymnasium and numpy 2.

Three incompatibilities are fixed here, and only here:

1. nes-py's ROM header arithmetic (``16 * header[4]`` etc.) overflows uint8 under numpy 2's
   promotion rules: the header is read as int64.
2. The smb env's RAM reads (``ram[0x6d] * 0x100 + ram[0x86]``, the digit sums of
   ``_read_mem_range``) overflow the same way: the env sees its RAM through a view that
   returns Python ints (writes go through to the emulator's memory).
3. The old 4-tuple gym API: ``MarioEnv`` is a ``gymnasium.Env`` with (obs, info) resets and
   5-tuple steps; a level ends with ``terminated`` (death or flag), and ``max_episode_steps``
   truncates.

Spec: ``mario:SuperMarioBros[-W-S]-vN`` (v0 original graphics ... v3 rectangles), with an
``actions`` kwarg: ``SIMPLE_MOVEMENT`` (the env's default), ``RIGHT_ONLY`` (the actor-critic
presets') or ``COMPLEX_MOVEMENT``.
Preprocessing: frame skip 4 with a max over the last two frames, the HUD cropped off, 84x84
grayscale, rewards scaled by 1/15 for training (the env's reward is in [-15, 15] per frame).
``info["is_success"]`` is ``flag_get``: episodes.csv and the evaluations report the share of
episodes that reach the flag.

``crop``: keep rows [top, bottom) of the 240-row screen. ``"auto"`` (the default) drops rows
0-31, the status bar (score, coins, world, the clock ticking down): the static and changing
text of a HUD is what stalled Pong's actor-critic until it was cropped. ``None`` keeps the
whole screen.
"""

from __future__ import annotations

import contextlib
import io
import re
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from a3c.errors import UserError
from envs.families import Family, prefixed, register_family
from envs.wrappers import crop_band, crop_rows, pixel_pipeline

SPEC = re.compile(r"^SuperMarioBros(?P<lost>2)?(?:-(?P<world>[1-8])-(?P<stage>[1-4]))?"
                  r"-v(?P<mode>[0-3])$")
ROM_MODES = ("vanilla", "downsample", "pixel", "rectangle")
SCREEN_ROWS = 240
HUD_ROWS = 32  # the status bar: its text is on rows 16-31, the sky above it
ACTION_SETS = ("SIMPLE_MOVEMENT", "RIGHT_ONLY", "COMPLEX_MOVEMENT")


class IntRAM:
    """A uint8 memory seen as Python ints (reads) and written through (writes)."""

    def __init__(self, buffer: np.ndarray):
        self.buffer = buffer

    def __getitem__(self, key: Any) -> Any:
        value = self.buffer[key]
        return int(value) if np.ndim(value) == 0 else value.astype(np.int64)

    def __setitem__(self, key: Any, value: Any) -> None:
        self.buffer[key] = value

    def __len__(self) -> int:
        return len(self.buffer)


def _patch_rom() -> None:
    from nes_py import _rom  # an optional extra (mario): imported when the family is used

    if getattr(_rom.ROM, "_a3c_patched", False):
        return
    _rom.ROM.header = property(lambda self: self.raw_data[:16].astype(np.int64))
    _rom.ROM._a3c_patched = True


def smb_class() -> type:
    """SuperMarioBrosEnv with integer RAM reads (built once, after the ROM patch)."""
    global _SMB
    if _SMB is None:
        # the old gym it imports prints a notice about itself: not the user's concern here
        with contextlib.redirect_stderr(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _patch_rom()
            from gym_super_mario_bros.smb_env import SuperMarioBrosEnv  # an optional extra (mario)

        class CompatSMB(SuperMarioBrosEnv):
            @property
            def ram(self) -> IntRAM:
                return self._int_ram

            @ram.setter
            def ram(self, buffer: np.ndarray) -> None:
                self._int_ram = IntRAM(buffer)

        _SMB = CompatSMB
    return _SMB


_SMB: type | None = None


def action_set(name: str) -> list[list[str]]:
    smb_class()
    from gym_super_mario_bros import actions  # an optional extra (mario)

    if name not in ACTION_SETS:
        raise UserError(f"mario: actions must be one of {', '.join(ACTION_SETS)}, got {name!r}")
    return [list(a) for a in getattr(actions, name)]


class MarioEnv(gym.Env):
    """One Super Mario Bros. game as a gymnasium env with a Discrete action set."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(self, rom_mode: str = "vanilla", target: tuple[int, int] | None = None,
                 lost_levels: bool = False, actions: str = "SIMPLE_MOVEMENT",
                 render_mode: str | None = None, copy_frames: bool = True):
        """``copy_frames`` False: ``step`` returns the emulator's own screen buffer (read-only),
        which the next step overwrites, for a wrapper that consumes each frame at once (the
        pixel pipeline's frame skip copies the two it keeps; copying all four of them took
        about 15% of a Mario step)."""
        smb = smb_class()
        self.copy_frames = copy_frames
        from nes_py.wrappers import JoypadSpace  # an optional extra (mario)

        self.nes = smb(rom_mode=rom_mode, lost_levels=lost_levels, target=target)
        self.combos = action_set(actions)
        buttons = JoypadSpace._button_map
        self.bytes = [sum(buttons[b] for b in combo) for combo in self.combos]
        self.action_space = gym.spaces.Discrete(len(self.bytes))
        self.observation_space = gym.spaces.Box(0, 255, (240, 256, 3), dtype=np.uint8)
        self.render_mode = render_mode

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> Any:
        super().reset(seed=seed)
        obs = self.nes.reset()
        return obs.copy(), {}

    def step(self, action: Any) -> Any:
        obs, reward, done, info = self.nes.step(self.bytes[int(action)])
        info = dict(info)
        info["is_success"] = bool(info.get("flag_get", False))  # episodes record it at the end
        if self.copy_frames:
            obs = obs.copy()
        else:
            obs = obs.view()
            obs.flags.writeable = False
        return obs, float(reward), bool(done), False, info

    def render(self) -> np.ndarray:
        return self.nes.screen.copy()

    def close(self) -> None:
        self.nes.close()


def parse(name: str) -> dict[str, Any]:
    m = SPEC.match(name)
    if not m:
        raise UserError(f"unknown mario env {name!r}: expected SuperMarioBros[-W-S]-vN, "
                        "e.g. mario:SuperMarioBros-1-1-v0")
    target = (int(m["world"]), int(m["stage"])) if m["world"] else None
    return {"rom_mode": ROM_MODES[int(m["mode"])], "target": target,
            "lost_levels": bool(m["lost"])}


def make(spec: str, *, training: bool = True, actions: str = "SIMPLE_MOVEMENT",
         frame_skip: int = 4, frame_stack: int = 0, screen_size: int = 84,
         reward_scale: float = 1 / 15, max_episode_steps: int = 10_000, crop: Any = "auto",
         render_mode: str | None = None) -> gym.Env:
    """``mario:SuperMarioBros[-W-S]-vN`` with the pixel preprocessing."""
    # the pipeline below consumes each raw frame before the next step (its frame skip copies
    # the two it keeps, else the gray resize makes a new array), so the frames are not copied
    env: gym.Env = MarioEnv(actions=actions, render_mode=render_mode, copy_frames=False,
                            **parse(spec.partition(":")[2]))
    rows = crop_band(crop, (HUD_ROWS, SCREEN_ROWS), SCREEN_ROWS)
    if rows is not None:
        env = crop_rows(env, *rows)
    return pixel_pipeline(env, training=training, frame_skip=frame_skip,
                          screen_size=screen_size, reward_scale=reward_scale,
                          frame_stack=frame_stack, max_episode_steps=max_episode_steps)


FAMILY = register_family(Family(
    "mario", "Super Mario Bros. (gym-super-mario-bros on nes-py)",
    ("mario:SuperMarioBros-1-1-v0", "mario:SuperMarioBros-v0"), prefixed("mario"), make,
    extra="mario", modules=("gym_super_mario_bros", "nes_py"), pixel=True,
    records_episodes=True))
