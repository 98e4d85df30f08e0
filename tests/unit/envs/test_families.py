"""Every family: made, reset and stepped headless; spec parsing, clear errors, custom factories."""

from __future__ import annotations

import importlib.util
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

from a3c.errors import UserError
from envs import env_info, family_of, frame_stack, make_env, make_vec_env, one_per_process
from tests.helpers import need

# spec, module it needs, kwargs, observation shape, actions
FAMILY_CASES = [
    ("PongNoFrameskip-v4", "ale_py", {}, (1, 84, 84), 6),
    ("ALE/Breakout-v5", "ale_py", {"frame_stack": 4}, (4, 84, 84), 4),
    ("MinAtar/Breakout-v1", "minatar", {}, (4, 10, 10), 3),
    ("VizdoomBasic-v1", "vizdoom", {}, (1, 84, 84), 4),
    ("mario:SuperMarioBros-1-1-v0", "gym_super_mario_bros", {}, (1, 84, 84), 7),
    ("mario:SuperMarioBros-1-1-v0", "gym_super_mario_bros", {"actions": "RIGHT_ONLY"},
     (1, 84, 84), 5),
    ("retro:Airstriker-Genesis-v0", "stable_retro", {}, (1, 84, 84), 8),
]


@pytest.mark.parametrize("spec,module,kwargs,shape,n_actions", FAMILY_CASES,
                         ids=[f"{c[0]}{'+' if c[2] else ''}" for c in FAMILY_CASES])
def test_family_constructs_resets_and_steps_headless(spec, module, kwargs, shape, n_actions):
    need(module)
    env = make_env(spec, **kwargs)
    try:
        assert env.observation_space.shape == shape
        assert env.observation_space.dtype == np.uint8
        assert env.action_space == gym.spaces.Discrete(n_actions)
        obs, _ = env.reset(seed=0)
        assert obs.shape == shape and obs.dtype == np.uint8
        assert env.observation_space.contains(obs)
        for _ in range(30):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            assert obs.shape == shape and np.isfinite(reward)
            if terminated or truncated:
                env.reset()
    finally:
        env.close()
    info = env_info(spec, kwargs)
    assert info.observation_space.shape == shape
    assert info.frame_stack == kwargs.get("frame_stack", 1)


def test_pixel_frames_are_not_blank_and_stacks_shift():
    need("ale_py")
    env = make_env("ALE/Breakout-v5", frame_stack=4)
    obs, _ = env.reset(seed=1)
    assert obs.max() > 0  # a real screen, not zeros
    new, *_ = env.step(0)
    np.testing.assert_array_equal(new[:3], obs[1:])  # newest frame last, history shifts


@pytest.mark.parametrize("spec,family", [
    ("CartPole-v1", "gym"), ("ALE/Pong-v5", "atari"), ("PongNoFrameskip-v4", "atari"),
    ("MinAtar/Breakout-v1", "minatar"), ("VizdoomBasic-v1", "doom"),
    ("mario:SuperMarioBros-1-1-v0", "mario"), ("retro:Airstriker-Genesis-v0", "retro"),
    ("trading:spread", "trading"), ("SpreadTrading-v0", "trading"),
    ("my_pkg.envs:MyEnv", "custom"),
])
def test_family_of_reads_the_spec(spec, family):
    assert family_of(spec) == family


@pytest.mark.parametrize("spec,message", [
    ("NoSuchEnv-v0", "unknown env 'NoSuchEnv-v0'"),
    ("mario:Luigi-v0", "expected SuperMarioBros"),
    ("trading:options", "trading:spread"),
    ("no_such_module_xyz:Factory", "cannot import no_such_module_xyz"),
    ("envs.trading:NoSuchFactory", "has no NoSuchFactory"),
])
def test_unknown_specs_give_a_clear_message(spec, message):
    with pytest.raises(UserError, match=message):
        make_env(spec)


def test_missing_family_package_names_the_pip_extra(monkeypatch):
    real = importlib.util.find_spec

    def fake(name, *a, **kw):
        return None if name == "vizdoom" else real(name, *a, **kw)

    monkeypatch.setattr(importlib.util, "find_spec", fake)
    with pytest.raises(UserError, match=r"pip install 'a3c-zmq\[doom\]'"):
        make_env("VizdoomBasic-v1")


@pytest.mark.parametrize("spec,message", [
    ("CartPole-v1", "bad --env-kwargs for CartPole-v1"),
    ("trading:spread", "bad generator settings for wavy.*no_such_setting"),
])
def test_bad_env_kwargs_are_a_user_error(spec, message):
    with pytest.raises(UserError, match=message):
        make_env(spec, no_such_setting=1)


def test_custom_factory_class_or_function(tmp_path, monkeypatch):
    (tmp_path / "my_envs.py").write_text(textwrap.dedent("""
        import gymnasium as gym
        def corridor(length=3):
            from gymnasium.envs.toy_text import FrozenLakeEnv
            return FrozenLakeEnv(desc=["S" + "F" * (length - 2) + "G"], is_slippery=False)
        class NotAnEnv:
            pass
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    env = make_env("my_envs:corridor", length=5)
    assert env.observation_space == gym.spaces.Discrete(5)
    with pytest.raises(UserError, match="not a gymnasium.Env"):
        make_env("my_envs:NotAnEnv")


def test_a_custom_factory_is_found_in_the_current_folder(tmp_path, monkeypatch):
    """``launch`` is a console script, whose sys.path lacks the current folder: a factory
    module beside the user is still found there."""
    (tmp_path / "here_envs.py").write_text("from gymnasium.envs.classic_control import "
                                           "CartPoleEnv as Pole\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    assert make_env("here_envs:Pole").action_space == gym.spaces.Discrete(2)
    with pytest.raises(UserError, match="cannot import not_here_envs"):
        make_env("not_here_envs:Pole")


def test_custom_envs_that_say_so_get_one_process_per_copy(tmp_path, monkeypatch):
    (tmp_path / "proc_envs.py").write_text(textwrap.dedent("""
        import os
        import gymnasium as gym
        import numpy as np
        class Pid(gym.Env):
            metadata = {"one_per_process": True}
            observation_space = gym.spaces.Box(0, 2**31, (1,), np.float32)
            action_space = gym.spaces.Discrete(2)
            def reset(self, *, seed=None, options=None):
                return np.array([os.getpid()], np.float32), {}
            def step(self, action):
                return np.array([os.getpid()], np.float32), 0.0, False, False, {}
        class Plain(Pid):
            metadata = {}
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    assert one_per_process("proc_envs:Pid") and not one_per_process("proc_envs:Plain")
    for spec, processes in (("proc_envs:Pid", 3), ("proc_envs:Plain", 1)):
        venv = make_vec_env(spec, 3)
        try:
            obs, _ = venv.reset(seed=0)
            assert len(set(obs[:, 0].tolist())) == processes
        finally:
            venv.close()


def test_frame_stack_is_read_from_the_spec_and_kwargs():
    assert frame_stack("ALE/Pong-v5", {"frame_stack": 4}) == 4
    assert frame_stack("ALE/Pong-v5", {}) == 1
    assert frame_stack("CartPole-v1", {"frame_stack": 4}) == 1



def test_a_bad_env_kwarg_value_is_one_line_naming_the_spec():
    """A keyword the env takes with a value it refuses (ale-py raises gymnasium's Error) is the
    same user error as an unknown keyword, for one env and for a vector env."""
    need("ale_py")
    for make in (lambda: make_env("PongNoFrameskip-v4", obs_type="bogus"),
                 lambda: make_vec_env("PongNoFrameskip-v4", 2, {"obs_type": "bogus"})):
        with pytest.raises(UserError, match="bad --env-kwargs for PongNoFrameskip-v4: "
                                            "Invalid observation type: bogus"):
            make()
    with pytest.raises(UserError, match="bad --env-kwargs for CartPole-v1: .*nope"):
        make_env("CartPole-v1", nope=1)
