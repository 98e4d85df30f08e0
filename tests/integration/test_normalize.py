"""--norm-obs and --norm-reward: the parallel Welford merge against numpy, the learner's checks
on a payload's statistics, the worker's reward scaling, and a real run whose checkpoint holds
the statistics of every sample its workers saw, which eval then uses."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from a3c.acting.stepper import Stepper
from a3c.config.algorithms import algorithm
from a3c.config.schema import TrainConfig
from a3c.config.settings import from_dict
from a3c.nn.models import build_model
from a3c.nn.normalize import NORM_PRIOR, Moments, NormDelta, RunningNorm, merge_moments
from a3c.runs.checkpoint import load_checkpoint
from a3c.wire.protocol import Episode, Message, ProtocolError, Stats
from envs import EnvInfo
from learner.normstats import NormStats
from tests.helpers import CountEnv, cli, free_port


def test_merged_moments_of_any_split_equal_the_union():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.5, size=(1000, 3)) * [1, 10, 0.1]
    cuts = sorted(rng.choice(np.arange(1, 1000), size=6, replace=False))
    n, mean, m2 = 0.0, np.zeros(3), np.zeros(3)
    for part in np.split(data, cuts)[::-1]:  # in another order than the data's
        m = Moments((3,))
        m.update(part[: len(part) // 2])
        m.update(part[len(part) // 2:])
        n, mean, m2 = merge_moments(n, mean, m2, m.n, m.mean, m.m2)
    assert n == 1000
    np.testing.assert_allclose(mean, data.mean(0), rtol=1e-12)
    np.testing.assert_allclose(m2 / n, data.var(0), rtol=1e-10)


def info(shape=(3,), low=-100.0) -> EnvInfo:
    return EnvInfo(gym.spaces.Box(low, 100.0, shape, np.float32), gym.spaces.Discrete(2),
                   None, None)


def norm_stats(norm: RunningNorm, envs: int = 4, t_max: int = 8) -> NormStats:
    cfg = TrainConfig(envs_per_worker=envs, t_max=t_max)
    return NormStats(norm, algorithm("a3c"), cfg, info(norm.obs_shape))


def test_workers_deltas_merged_on_the_learner_are_the_statistics_of_all_their_samples():
    rng = np.random.default_rng(1)
    norm = RunningNorm((3,), norm_obs=True, norm_reward=True)
    learner = norm_stats(norm, envs=4, t_max=50)
    seen, rets = [], []
    for _worker in range(3):
        delta = NormDelta(RunningNorm((3,), True, True), n_envs=4, gamma=0.9)
        for _ in range(5):  # five payloads of 10 vector steps each
            for _ in range(10):
                obs = rng.normal(5, 3, size=(4, 3))
                delta.observe(obs)
                seen.append(obs)
                r = rng.normal(size=4)
                before = delta.returns * 0.9 + r
                delta.reward(r, np.zeros(4, bool), np.ones(4, bool))
                rets.append(before)
            msg = Message("gradients", tensors=delta.take())
            deltas = learner.take(msg)
            assert not msg.tensors  # taken off before the rule sees the payload
            learner.check_counts(deltas, msg, Stats(steps=40))
            learner.merge(deltas)
    allobs, allret = np.concatenate(seen), np.concatenate(rets)
    total = NORM_PRIOR + len(allobs)
    assert float(norm.obs_count) == pytest.approx(total)
    # the prior (mean 0, variance 1 over 1e-4 samples) weighs nothing at float32 precision
    np.testing.assert_allclose(norm.obs_mean.detach().numpy(), allobs.mean(0), rtol=1e-5)
    np.testing.assert_allclose(norm.obs_var.detach().numpy(), allobs.var(0), rtol=1e-4)
    np.testing.assert_allclose(norm.ret_var.detach().numpy(), [allret.var()], rtol=1e-4)
    x = torch.from_numpy(allobs[:5]).float()
    want = np.clip((allobs[:5] - allobs.mean(0)) / np.sqrt(allobs.var(0) + 1e-8), -10, 10)
    np.testing.assert_allclose(norm(x).numpy(), want, rtol=1e-4, atol=1e-4)


def delta_msg(n=10.0, mean=None, m2=None, shape=(3,), dtype=np.float64, drop=None):
    t = {"norm_obs_n": np.array([n]), "norm_obs_mean": np.zeros(shape) if mean is None else mean,
         "norm_obs_m2": np.ones(shape) if m2 is None else m2}
    t = {k: v.astype(dtype) for k, v in t.items() if k != drop}
    return Message("gradients", tensors=t)


@pytest.mark.parametrize("msg,reason", [
    (delta_msg(drop="norm_obs_m2"), "shape"),
    (delta_msg(dtype=np.float32), "shape"),
    (delta_msg(shape=(4,)), "shape"),
    (delta_msg(n=2.5), "body"),
    (delta_msg(n=-1.0), "body"),
    (delta_msg(m2=-np.ones(3)), "body"),
    (delta_msg(mean=np.full(3, 1e12)), "body"),
    (delta_msg(mean=np.array([0.0, 500.0, 0.0])), "body"),  # outside the space's bounds
])
def test_bad_statistics_are_rejected(msg, reason):
    norm = RunningNorm((3,), True, False)
    with pytest.raises(ProtocolError) as e:
        norm_stats(norm).take(msg)
    assert e.value.reason == reason


def test_a_delta_counting_more_than_its_payload_covers_is_rejected_and_not_merged():
    norm = RunningNorm((3,), True, False)
    stats = norm_stats(norm, envs=4, t_max=8)  # 32 vector-step observations + 4 first ones
    ok = delta_msg(n=36.0)
    stats.check_counts(stats.take(ok), ok, Stats(steps=30))
    forged = delta_msg(n=37.0, mean=np.full(3, 50.0))
    deltas = stats.take(forged)
    with pytest.raises(ProtocolError) as e:
        stats.check_counts(deltas, forged, Stats(steps=30))
    assert e.value.reason == "counts"
    assert float(norm.obs_count) == NORM_PRIOR and float(norm.obs_mean.detach().abs().max()) == 0


def test_workers_learn_from_scaled_rewards_and_report_the_envs_own_returns():
    venv = gym.vector.SyncVectorEnv([lambda: CountEnv(4)] * 2,
                                    autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    cfg = TrainConfig(env="x", envs_per_worker=2)
    cfg.model.norm_reward = True
    model = build_model(cfg, venv.single_observation_space, venv.single_action_space)
    assert model.norm is not None
    with torch.no_grad():
        model.norm.ret_var.fill_(4.0 - 1e-8)  # as the learner last sent: std 2
    stepper = Stepper(venv, model, seed=0, norm=NormDelta(model.norm, 2, 0.9))
    rewards = [stepper.advance(np.zeros(2, np.int64), None).reward for _ in range(6)]
    np.testing.assert_allclose(rewards[0], [0.5, 0.5], rtol=1e-6)  # 1 / 2
    assert stepper.take_finished() == [Episode(4.0, 4), Episode(4.0, 4)]


def test_norm_obs_refuses_pixels():
    from a3c.errors import UserError

    cfg = TrainConfig()
    cfg.model.norm_obs = True
    with pytest.raises(UserError, match="--norm-obs"):
        build_model(cfg, gym.spaces.Box(0, 255, (1, 84, 84), np.uint8), gym.spaces.Discrete(3))


@pytest.mark.slow
def test_a_run_checkpoints_every_samples_statistics_and_eval_uses_them(tmp_path):
    run = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--plain", "--env", "Pendulum-v1", "--algo", "ppo",
               "--norm-obs", "--norm-reward", "--envs-per-worker", "2", "--t-max", "64",
               # the statistics, not the learning: 4 minibatch steps a rollout, not the
               # preset's 640 (most of this test's 45 s, measured 2026-12-25)
               "--epochs", "2", "--minibatches", "2", "--total-steps", "6000",
               "--target-return", "none", "--eval-episodes", "2",
               "--run-dir", str(run), "--bind", f"tcp://127.0.0.1:{free_port()}", timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((run / "summary.json").read_text())
    ckpt = load_checkpoint(run).payload
    state, steps = ckpt["model"], ckpt["counters"]["env_steps"]
    # every counted step's return was merged once; every observation the workers saw (the
    # first of each env and one per env and vector step, reset steps included) too
    assert float(state["norm.ret_count"]) == pytest.approx(NORM_PRIOR + steps)
    first = 2 * 2
    extra = float(state["norm.obs_count"]) - NORM_PRIOR - steps
    assert first - 1e-6 <= extra <= first + summary["episodes"] + 1e-6
    obs_var = state["norm.obs_var"].numpy()
    assert (obs_var > 0.01).all() and not np.allclose(obs_var, 1.0)
    # eval's model is the checkpoint's, statistics and all
    from a3c.acting.episodes import load_model

    model, cfg, _ = load_model(str(run))
    assert cfg.model.norm_obs and model.norm is not None
    torch.testing.assert_close(model.norm.obs_mean.detach(), state["norm.obs_mean"])
    out = cli("eval", "--checkpoint", str(run), "--episodes", "2", timeout=120)
    assert out.returncode == 0 and "Pendulum-v1" in out.stdout, out.stderr
    # a model without those statistics acts differently on the same observation
    fresh = build_model(from_dict(ckpt["config"]), gym.spaces.Box(-8, 8, (3,), np.float32),
                        gym.spaces.Box(-2, 2, (1,), np.float32))
    fresh.load_state_dict({k: v for k, v in state.items() if not k.startswith("norm.")},
                          strict=False)
    obs = torch.tensor([[0.5, -0.5, 3.0]])
    assert not torch.allclose(model.step(obs, None)[0], fresh.step(obs, None)[0])
