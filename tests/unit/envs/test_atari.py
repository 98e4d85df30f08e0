"""Atari (ale-py and EnvPool): DeepMind preprocessing, cropping, the emulator's RAM, lives."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from a3c.acting.stepper import Stepper
from a3c.errors import UserError
from a3c.wire.protocol import Episode
from envs import make_env, make_vec_env
from envs.wrappers import EpisodicLife
from tests.helpers import need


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


@pytest.mark.parametrize("spec,kwargs,message", [
    ("envpool:Pong", {}, "expected envpool:GAME-v5"),
    ("envpool:NoSuchGame-v5", {}, "ale-py has no ALE/NoSuchGame-v5"),
    ("envpool:Pong-v5", {"sticky": 0.25}, "bad --env-kwargs for envpool:Pong-v5: sticky"),
])
def test_envpool_bad_specs_are_user_errors(spec, kwargs, message):
    need("envpool")
    with pytest.raises(UserError, match=message):
        make_vec_env(spec, 2, kwargs)
