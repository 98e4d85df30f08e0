"""Env families, the project's own env and wrappers, the Mario compatibility layer."""

from __future__ import annotations

import importlib.util
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from a3c.errors import UserError
from a3c.protocol import Episode
from a3c.stepper import Stepper
from envs import env_info, family_of, frame_stack, make_env, make_vec_env, one_per_process
from envs.trading import (
    CSVStreamer,
    SpreadTrading,
    evaluate_policy,
    flip_policy,
    random_policy,
    read_quotes,
    sample_csv,
    spread_quote,
)
from envs.wrappers import AllowBacktracking, Discretizer, EpisodicLife


def need(module: str) -> None:
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} is not installed (pip install -e '.[all]' installs every family)")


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


def test_atari_training_wrappers_only_in_training():
    need("ale_py")
    from envs.wrappers import EpisodicLife as EL

    def layers(env):
        out = []
        while isinstance(env, gym.Wrapper):
            out.append(type(env).__name__)
            env = env.env
        return out

    train, play = make_env("ALE/Breakout-v5"), make_env("ALE/Breakout-v5", training=False)
    assert {"ClipReward", EL.__name__, "AtariPreprocessing", "FireReset"} <= set(layers(train))
    assert "ClipReward" not in layers(play) and EL.__name__ not in layers(play)
    # episode statistics sit below the training-only wrappers
    order = layers(train)
    assert order.index("RecordEpisodeStatistics") > order.index(EL.__name__)


def test_pong_is_cropped_to_its_playing_field():
    """Pong's score and white bars never move; by default only the field is kept (84x84)."""
    need("ale_py")
    from envs.atari import game_of, resolve_crop

    assert [game_of(s) for s in ("PongNoFrameskip-v4", "ALE/Pong-v5", "BreakoutDeterministic-v4")
            ] == ["Pong", "Pong", "Breakout"]
    assert resolve_crop("ALE/Pong-v5", "auto") == (34, 193)
    assert resolve_crop("ALE/Breakout-v5", "auto") is None
    assert resolve_crop("ALE/Breakout-v5", [30, 200]) == (30, 200)

    def first_frame(**kw):
        env = make_env("PongNoFrameskip-v4", **kw)
        obs, _ = env.reset(seed=0)
        env.close()
        return obs[0]

    field, whole = first_frame(), first_frame(crop=None)
    assert field.shape == whole.shape == (84, 84)
    for rows in ([0, 210], [200, 210], [1, 2]):  # any band, however thin, gives 84x84
        assert first_frame(crop=rows).shape == (84, 84)
    # the whole screen has a white bar (gray 236) across it; the field has none, only the
    # background (gray 87) on its top and bottom rows
    assert (whole == 236).all(axis=1).any()
    assert not (field == 236).all(axis=1).any()
    assert np.median(field[[0, -1]]) == 87
    for bad in ("middle", [200, 100], [0, 300], [1]):
        with pytest.raises(UserError, match="crop"):
            make_env("PongNoFrameskip-v4", crop=bad)


@pytest.mark.parametrize("spec", ["PongNoFrameskip-v4", "ALE/Breakout-v5"])
def test_atari_emulator_returns_its_ram_and_the_frames_are_the_screens(spec):
    """Below the preprocessing the ALE env copies its 128 bytes of RAM each emulated frame, not
    the screen (envs.atari.ScreenShape); the frames trained on are those made from the RGB
    screen, step for step (no-op starts, life loss, FIRE and game over included)."""
    need("ale_py")
    fast, rgb = make_env(spec), make_env(spec, obs_type="rgb")
    try:
        assert fast.unwrapped.observation_space.shape == (128,)
        assert rgb.unwrapped.observation_space.shape == (210, 160, 3)
        assert fast.observation_space == rgb.observation_space
        actions = np.random.default_rng(0).integers(0, fast.action_space.n, 600)
        ends = 0
        for seed in (0, 1):
            a, b = fast.reset(seed=seed)[0], rgb.reset(seed=seed)[0]
            np.testing.assert_array_equal(a, b)
            for act in actions:
                (a, ra, ta, _, _), (b, rb, tb, _, _) = fast.step(act), rgb.step(act)
                np.testing.assert_array_equal(a, b)
                assert (ra, ta) == (rb, tb)
                if ta:
                    ends += 1
                    np.testing.assert_array_equal(fast.reset()[0], rgb.reset()[0])
            assert a.std() > 0
        assert ends > 0 or spec.startswith("Pong")  # Breakout loses lives within 600 steps
    finally:
        fast.close()
        rgb.close()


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


# ---- the spread-trading env ------------------------------------------------------------------

@pytest.mark.parametrize("kwargs", [
    {}, {"generator": "random_walk", "ba_spread": 0.1}, {"generator": "csv"},
    {"generator": "csv", "observe": "spread", "random_start": True},
    {"generator": "wavy", "n_products": 2, "spread_coefficients": [1, -1], "trading_fee": 0.01,
     "time_fee": 0.001, "history_length": 3},
])
def test_spread_trading_passes_gymnasiums_env_checker(kwargs):
    env = SpreadTrading(**kwargs)
    check_env(env, skip_render_check=True)
    assert gym.make("SpreadTrading-v0", **kwargs).observation_space == env.observation_space


def test_spread_trading_accounting():
    # one product, quotes (bid, ask) = (1, 2), (3, 4), (5, 6), ... : buy at 2, sell at 5 = +3
    class Steps(CSVStreamer):
        def __init__(self):
            self.data = np.array([[1.0 + 2 * i, 2.0 + 2 * i] for i in range(10)])
            self.n_products = 1
            self.path = "-"

    env = SpreadTrading(Steps(), history_length=1, trading_fee=0.1, time_fee=0.01)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, [1, 2, 0, 1, 0, 0])
    obs, r, *_, info = env.step(1)  # buy at the ask, 2
    assert info["position"] == "long" and obs[2] == 2.0 and r == pytest.approx(-0.11)
    env.step(0)  # hold
    _, r, *_, info = env.step(2)  # sell at the bid of (5, 6)
    assert info["realized_pnl"] == pytest.approx(3.0) and info["position"] == "flat"
    assert r == pytest.approx(3.0 - 0.1 - 0.01)
    _, r, *_, info = env.step(2)  # open a short at 7
    _, r, *_, info = env.step(1)  # close at the ask of (9, 10): -3
    assert info["realized_pnl"] == pytest.approx(-3.0) and info["total_pnl"] == pytest.approx(0)


def test_spread_quote_of_a_pair():
    row = np.array([10.0, 10.5, 4.0, 4.2])
    assert spread_quote(row, np.array([1.0, -1.0])) == pytest.approx((10.0 - 4.2, 10.5 - 4.0))
    assert spread_quote(row, np.array([2.0, 1.0])) == pytest.approx((24.0, 25.2))


def test_episodes_truncate_at_their_length_or_when_data_runs_out():
    env = SpreadTrading(episode_length=5)
    env.reset(seed=0)
    ends = [env.step(0)[3] for _ in range(5)]
    assert ends == [False] * 4 + [True]
    short = SpreadTrading("csv", episode_length=10_000)
    short.reset(seed=0)
    rows = len(short.generator.data)  # type: ignore[attr-defined]
    steps = 0
    while True:
        *_, terminated, truncated, info = short.step(0)
        steps += 1
        assert not terminated and steps <= rows
        if truncated:
            break
    assert info["status"] == "no more data" and steps == rows - short.history_length + 1


def test_csv_streamer_with_and_without_header(tmp_path):
    body = "1.0,1.1\n2.0,2.2\n3.0,3.3\n"
    (tmp_path / "h.csv").write_text("bid,ask\n" + body)
    (tmp_path / "n.csv").write_text(body)
    for name in ("h.csv", "n.csv"):
        np.testing.assert_allclose(read_quotes(str(tmp_path / name)),
                                   [[1.0, 1.1], [2.0, 2.2], [3.0, 3.3]])
    # header=False on a file with a header: the header row is data, and not numbers
    with pytest.raises(UserError, match="line 1: not numbers"):
        read_quotes(str(tmp_path / "h.csv"), header=False)
    # header=True drops the first line even when it is numeric
    assert len(read_quotes(str(tmp_path / "n.csv"), header=True)) == 2
    assert CSVStreamer().n_products == 2 and sample_csv().is_file()


@pytest.mark.parametrize("text,message", [
    ("bid,ask\n1.0,1.1\n2.0,x\n", "line 3: not numbers"),
    ("1.0,1.1\n2.0,2.1,3.0\n", "line 2: expected 2 columns"),
    ("1.0,1.1,2.0\n", "line 1: expected an even number"),
    ("1.0,1.1\n2.0,1.0\n", "line 2: a bid above its ask"),
    ("1.0,1.1\nnan,1.0\n", "line 2: not finite"),
    ("bid,ask\n", "no quote rows"),
])
def test_csv_streamer_rejects_malformed_rows(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(UserError, match=message):
        read_quotes(str(path))


def test_reference_baselines_over_1000_trials():
    env = SpreadTrading("wavy", ba_spread=0.05, trading_fee=0.01)
    rand = evaluate_policy(env, random_policy, trials=1000, steps=100, seed=0)
    flip = evaluate_policy(env, flip_policy, trials=1000, steps=100, seed=0)
    assert rand.shape == flip.shape == (1000,)
    # both trade blindly: on average they pay the spread and the fees
    assert rand.mean() < 0 and flip.mean() < 0
    assert not np.allclose(rand, flip)


# ---- wrappers on hand-made envs --------------------------------------------------------------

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


class LivesEnv(gym.Env):
    """A game of 3 lives, one lost every 4 steps; the game is over with the last."""

    observation_space = gym.spaces.Box(0, 255, (2,), np.uint8)
    action_space = gym.spaces.Discrete(2)

    def __init__(self):
        self.ale = self
        self.t = 0
        self.resets = 0

    def lives(self):
        return 3 - self.t // 4

    def reset(self, *, seed=None, options=None):
        self.t = 0
        self.resets += 1
        return np.zeros(2, np.uint8), {}

    def step(self, action):
        self.t += 1
        return np.zeros(2, np.uint8), 1.0, self.lives() == 0, False, {}


def test_episodic_life_ends_episodes_per_life_and_records_whole_games():
    base = LivesEnv()
    env = EpisodicLife(gym.wrappers.RecordEpisodeStatistics(base))
    venv = gym.vector.SyncVectorEnv([lambda: env], autoreset_mode="NextStep")
    venv.metadata = {**venv.metadata, "episode_stats": "info"}

    class Zero:
        norm = None

        def initial_state(self, n):
            return None

        def to_env(self, actions):
            return actions

    stepper = Stepper(venv, Zero(), seed=0)  # type: ignore[arg-type]
    dones = 0
    for _ in range(26):
        tr = stepper.advance(np.zeros(1, dtype=np.int64), None)
        dones += int(tr.done[0])
    # lives lost at steps 4 and 8 end learning episodes, the game ends at 12: the reset steps
    # (one after each end) do not count; a whole game of 12 rewards is one reported episode
    assert dones >= 4
    finished = stepper.take_finished()
    assert finished[0] == Episode(12.0, 12) and len(finished) == 2
    assert base.resets == 1 + len(finished)  # only a finished game reset the emulator


# ---- Mario on numpy 2 ------------------------------------------------------------------------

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


def test_the_catch_test_env_and_its_pong_frame():
    """tests/catch_env.py, the pixel tests' small game: a valid env; with ``pong_frame`` it
    has Pong's static white bars and a score that counts the points."""
    from tests.catch_env import BALL_GRAY, Catch

    for pong_frame in (False, True):
        check_env(Catch(pong_frame=pong_frame), skip_render_check=True)
    env = Catch(balls=2, pong_frame=True)
    obs, _ = env.reset(seed=0)
    assert (obs[0, 12:16] == BALL_GRAY).all() and (obs[0, 78:82] == BALL_GRAY).all()
    score_rows = obs[0, 2:9].copy()
    rewards, done, steps = [], False, 0
    while not done:
        obs, reward, done, truncated, _ = env.step(0)
        rewards.append(reward)
        steps += 1
        assert not truncated
    assert sorted(set(rewards)) in ([-1.0, 0.0], [0.0, 1.0], [-1.0, 0.0, 1.0])
    assert sum(r != 0 for r in rewards) == 2 and steps == 2 * 20  # 60 rows, 3 a step
    assert (obs[0, 2:9] != score_rows).any()  # two points on the board


@pytest.mark.parametrize("spec,scale", [
    ("VizdoomDefendCenter-v1", 1.0),  # +1 a kill, -1 at death
    ("VizdoomHealthGathering-v1", 0.01),  # +1 a tic, -100 at death
])
def test_doom_training_rewards_are_scaled_per_scenario(spec, scale):
    """Each training reward is the game's own (the episode statistics below the scaling)
    times the scenario's scale; an explicit reward_scale wins."""
    need("vizdoom")
    for kwargs, want in (({}, scale), ({"reward_scale": 0.5}, 0.5)):
        env = make_env(spec, **kwargs)
        env.action_space.seed(0)
        raw = scaled = 0.0
        for episode in range(3):  # a random episode of Defend the Center may sum to 0
            env.reset(seed=episode)
            done = False
            while not done:
                _, r, terminated, truncated, info = env.step(env.action_space.sample())
                scaled += float(r)
                done = terminated or truncated
            raw += float(info["episode"]["r"])
        env.close()
        assert raw != 0 and scaled == pytest.approx(raw * want), (kwargs, raw, scaled)


def test_envpool_frames_and_spaces_are_the_atari_familys():
    """envpool:Pong-v5 trains on EnvPool's frames and evaluates on ale-py's: both are Pong's
    cropped 84x84 field, nearly pixel for pixel (both resize with INTER_AREA), in the same
    spaces."""
    need("envpool")
    venv = make_vec_env("envpool:Pong-v5", 2)
    env = make_env("envpool:Pong-v5", training=False)
    atari = make_env("PongNoFrameskip-v4")
    try:
        assert venv.single_observation_space == env.observation_space == atari.observation_space
        assert venv.single_action_space == env.action_space == gym.spaces.Discrete(6)
        assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
        obs, _ = venv.reset(seed=3)
        first, _ = env.reset(seed=3)
        assert obs.shape == (2, 1, 84, 84) and obs.dtype == np.uint8
        # the field, not the score: rows 34-193 of the screen, as the atari family crops it
        assert np.abs(obs[0].astype(int) - first.astype(int)).mean() < 1.0
        full = make_vec_env("envpool:Pong-v5", 1, {"crop": None})
        whole, _ = full.reset(seed=3)
        full.close()
        assert np.abs(whole[0].astype(int) - obs[0].astype(int)).mean() > 5
    finally:
        venv.close()
        env.close()
        atari.close()


def test_envpool_episodes_are_whole_games_with_real_scores():
    """For training a lost life ends the learning episode and rewards are clipped to +1; the
    reported episodes are whole games (3 lives) with Space Invaders' real scores (5-30 a
    kill), and the step after each end is a reset step (NEXT_STEP)."""
    need("envpool")
    venv = make_vec_env("envpool:SpaceInvaders-v5", 2)
    try:
        venv.reset(seed=0)
        rng = np.random.default_rng(0)
        games, clipped, ends = [], np.zeros(2), np.zeros(2, dtype=int)
        prev = np.zeros(2, dtype=bool)
        while len(games) < 2:
            obs, reward, terminated, truncated, info = venv.step(rng.integers(0, 6, 2))
            assert set(np.unique(reward)) <= {0.0, 1.0}
            assert not reward[prev].any()  # reset steps pay nothing
            clipped += reward
            done = terminated | truncated
            ends += done
            prev = done
            if "_episode" in info:
                for i in np.flatnonzero(info["_episode"]):
                    games.append((float(info["episode"]["r"][i]), clipped[i], ends[i]))
                    clipped[i], ends[i] = 0, 0
        for score, kills, lives in games:
            assert lives == 3  # one learning episode a life, then the game ends
            assert kills > 0 and score >= 5 * kills
    finally:
        venv.close()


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


@pytest.mark.parametrize("spec,kwargs,message", [
    ("envpool:Pong", {}, "expected envpool:GAME-v5"),
    ("envpool:NoSuchGame-v5", {}, "ale-py has no ALE/NoSuchGame-v5"),
    ("envpool:Pong-v5", {"sticky": 0.25}, "bad --env-kwargs for envpool:Pong-v5: sticky"),
])
def test_envpool_bad_specs_are_user_errors(spec, kwargs, message):
    need("envpool")
    with pytest.raises(UserError, match=message):
        make_vec_env(spec, 2, kwargs)
