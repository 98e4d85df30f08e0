"""stable-retro (Airstriker, Sonic): one process per copy, the button wrappers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from a3c.errors import UserError
from envs import make_env, make_vec_env
from envs.wrappers import AllowBacktracking, Discretizer
from tests.helpers import need


def test_retro_vector_env_runs_each_copy_in_its_own_process():
    need("stable_retro")
    venv = make_vec_env("retro:Airstriker-Genesis-v0", 2)
    try:
        assert isinstance(venv, gym.vector.AsyncVectorEnv)
        obs, _ = venv.reset(seed=0)
        assert obs.shape == (2, 1, 84, 84)
        venv.step(np.array([0, 1]))
    finally:
        venv.close()


def test_sonic_without_its_rom_says_how_to_import_one():
    need("stable_retro")
    import stable_retro

    try:
        stable_retro.data.get_romfile_path("SonicTheHedgehog-Genesis")
        pytest.skip("a Sonic ROM is imported here")
    except FileNotFoundError:
        pass
    with pytest.raises(UserError, match="stable_retro.import"):
        make_env("retro:SonicTheHedgehog-Genesis-v0")


class PadEnv(gym.Env):
    """A MultiBinary pad that records what it was sent and pays ``rewards`` in turn."""

    def __init__(self, rewards=(), n_buttons=12):
        self.action_space = gym.spaces.MultiBinary(n_buttons)
        self.observation_space = gym.spaces.Box(0, 1, (1,), np.float32)
        self.rewards = list(rewards)
        self.sent: list[np.ndarray] = []
        self.t = 0

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.sent.append(np.asarray(action))
        r = self.rewards[self.t] if self.t < len(self.rewards) else 0.0
        self.t += 1
        return np.zeros(1, np.float32), r, False, False, {}


def test_discretizer_sends_the_button_arrays():
    from envs.retro import SONIC_COMBOS

    buttons = ["B", "A", "MODE", "START", "UP", "DOWN", "LEFT", "RIGHT", "C", "Y", "X", "Z"]
    pad = PadEnv()
    env = Discretizer(pad, buttons, SONIC_COMBOS)
    assert env.action_space == gym.spaces.Discrete(7)
    for a in range(7):
        env.step(a)
    expect = np.zeros((7, 12), dtype=np.int8)
    for row, names in enumerate([["LEFT"], ["RIGHT"], ["LEFT", "DOWN"], ["RIGHT", "DOWN"],
                                 ["DOWN"], ["DOWN", "B"], ["B"]]):
        for name in names:
            expect[row, buttons.index(name)] = 1
    np.testing.assert_array_equal(np.array(pad.sent), expect)
    with pytest.raises(ValueError, match="unknown button"):
        Discretizer(PadEnv(), buttons, [["JUMP"]])


def test_allow_backtracking_is_never_negative_and_sums_to_the_best_progress():
    rng = np.random.default_rng(0)
    steps = rng.normal(0, 1, 200)
    env = AllowBacktracking(PadEnv(rewards=steps))
    env.reset()
    got = [env.step(0)[1] for _ in range(200)]
    assert min(got) >= 0
    assert sum(got) == pytest.approx(max(0.0, np.cumsum(steps).max()))
    env.reset()  # progress starts again from 0
    assert env.step(0)[1] == pytest.approx(max(0.0, steps[0]))
