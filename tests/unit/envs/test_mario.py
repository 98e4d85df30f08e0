"""Super Mario Bros. on numpy 2: RAM, positions, the flag, the HUD crop, frames not copied."""

from __future__ import annotations

import numpy as np
import pytest

from a3c.errors import UserError
from envs import make_env
from tests.helpers import need


def test_int_ram_reads_ints_and_writes_through():
    from envs.mario import IntRAM

    buf = np.array([200, 100, 7], dtype=np.uint8)
    ram = IntRAM(buf)
    assert ram[0] * 0x100 + ram[1] == 200 * 256 + 100  # overflows with raw uint8 under numpy 2
    assert ram[0:2].dtype == np.int64
    ram[2] = 9
    assert buf[2] == 9 and len(ram) == 3


def test_mario_reports_real_positions_and_ends_with_a_death():
    need("gym_super_mario_bros")
    env = make_env("mario:SuperMarioBros-1-1-v0", actions="RIGHT_ONLY")
    env.reset(seed=0)
    right = 1  # RIGHT_ONLY: NOOP, right, right+A, right+B, right+A+B
    x0 = None
    for _ in range(400):
        _, _, terminated, truncated, info = env.step(right)
        x0 = info["x_pos"] if x0 is None else x0
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["x_pos"] > x0 and "episode" in info
    assert info["is_success"] is False and not info["flag_get"]  # a death is no success
    env.close()


def test_mario_reaching_the_flag_is_a_success():
    """``is_success`` is ``flag_get``: the game's mode byte set to "end of world" (what the
    flag pole sets) ends the episode with both true."""
    need("gym_super_mario_bros")
    env = make_env("mario:SuperMarioBros-1-1-v0", frame_skip=1)
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(1)
    assert not terminated and info["is_success"] is False
    env.unwrapped.nes.ram[0x0770] = 2
    _, _, terminated, _, info = env.step(1)
    assert terminated and info["flag_get"] and info["is_success"] is True
    env.close()


def test_mario_frames_are_cropped_below_the_hud():
    """The default crop drops the status bar (rows 0-31: score, coins, world, the clock): the
    observation is the rest of the screen at 84x84, where the whole screen's would show it."""
    need("gym_super_mario_bros")
    from envs.wrappers import to_gray84

    frames = {}
    for crop in ("auto", None, [100, 240]):
        env = make_env("mario:SuperMarioBros-1-1-v0", crop=crop, frame_skip=1)  # no max
        obs, _ = env.reset(seed=0)
        for _ in range(30):
            obs, *_ = env.step(1)
        screen = env.unwrapped.render()
        frames[str(crop)] = obs, screen
        env.close()
    obs, screen = frames["auto"]
    assert screen.shape == (240, 256, 3) and obs.shape == (1, 84, 84)
    assert np.array_equal(obs[0], to_gray84(screen[32:]))
    assert screen[16:32].std() > 10  # the HUD's text is there to crop
    obs, screen = frames["None"]
    assert np.array_equal(obs[0], to_gray84(screen))
    assert np.array_equal(frames["[100, 240]"][0][0], to_gray84(frames["[100, 240]"][1][100:]))
    with pytest.raises(UserError, match="crop rows must satisfy"):
        make_env("mario:SuperMarioBros-1-1-v0", crop=[0, 300])


def test_mario_frames_are_not_copied_yet_every_observation_stays_as_returned(monkeypatch):
    """The pipeline takes the emulator's screen buffer without a copy (read-only; the next
    step overwrites it): 60 observations, frame skip 4 with its max, equal those of an env
    that copies every frame, and each one kept stays as it was when returned."""
    need("gym_super_mario_bros")
    from envs import mario

    def play(copies: bool) -> list:
        env = make_env("mario:SuperMarioBros-1-1-v0", actions="RIGHT_ONLY")
        obs, _ = env.reset(seed=0)
        kept, at_return = [obs], [obs.copy()]
        for i in range(60):
            obs, _, terminated, truncated, _ = env.step(1 + i % 4)
            kept.append(obs)
            at_return.append(obs.copy())
            assert not (terminated or truncated)
        raw = env.unwrapped
        frame = raw.step(0)[0]
        assert frame.flags.writeable is copies and raw.copy_frames is copies
        env.close()
        assert all(np.array_equal(k, r) for k, r in zip(kept, at_return, strict=True))
        return kept

    fast = play(False)

    class Copying(mario.MarioEnv):
        def __init__(self, **kwargs):
            super().__init__(**{**kwargs, "copy_frames": True})

    monkeypatch.setattr(mario, "MarioEnv", Copying)
    copied = play(True)
    assert all(np.array_equal(a, b) for a, b in zip(fast, copied, strict=True))
    assert len({a.tobytes() for a in fast}) > 30  # the screen moved
