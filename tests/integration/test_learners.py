"""--learners K: data-parallel ppo and impala learners over torch.distributed (gloo), with
real processes."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from a3c.acting.stepper import Stepper
from a3c.config.algorithms import algorithm, load
from a3c.nn.models import build_model, signature_extra
from a3c.nn.params import FlatParams, model_signature
from envs import env_info, make_vec_env
from learner.dataparallel import head_group
from tests.helpers import ROOT, cli, config, free_port, launch_and_kill
from workers.agents import RolloutAgent

PY = [sys.executable, "-m", "a3c.app.cli"]


def rollout(cfg, envs: int):
    """A real CartPole rollout of ``envs`` columns from a fresh model of the run's config."""
    info = env_info(cfg.env)
    model = build_model(cfg, info.observation_space, info.action_space)
    agent = RolloutAgent(cfg, Stepper(make_vec_env(cfg.env, envs), model, 3), FlatParams(model),
                         0, 3)
    tensors, _, _ = agent.produce(None)
    return {k: np.ascontiguousarray(v) for k, v in tensors.items()}


def rule_of(cfg):
    info = env_info(cfg.env)
    torch.manual_seed(0)
    model = build_model(cfg, info.observation_space, info.action_space)
    sig = model_signature(model, signature_extra(cfg, info.observation_space,
                                                 info.action_space))
    return load(algorithm(cfg.algo).rule)(model, cfg, info), sig


@pytest.mark.parametrize("algo, extra", [
    ("impala", {}),
    # one minibatch a epoch (the union of the ranks' shares), no per-minibatch normalization:
    # the same update as one learner's, step for step
    ("ppo", {"minibatches": 1, "epochs": 3, "norm_adv": False}),
])
def test_an_update_on_two_ranks_is_one_learners_update(algo, extra):
    cfg = config(algo=algo, env="CartPole-v1", hidden=[16], envs_per_worker=5, t_max=6,
                 optimizer="adam", lr=3e-3, max_grad_norm=0.5, **extra)
    ro = rollout(cfg, 5)  # 5 columns: 2 for rank 0, 3 for rank 1
    alone, _ = rule_of(cfg)
    head, sig = rule_of(cfg)
    # the rank's own model starts elsewhere: the head's state reaches it when it joins
    torch.manual_seed(123)
    bind = f"tcp://127.0.0.1:{free_port()}"
    rank = subprocess.Popen([*PY, "rank", "--connect", bind, "--rank", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        opts = SimpleNamespace(learners=2, learners_bind=bind, device="cpu")
        head.group = head_group(opts, cfg, sig, head, lambda text: None)
        if algo == "ppo":
            s_alone, s_head = alone.learn([ro], 0.1), head.learn([ro], 0.1)
        else:
            s_alone, s_head = alone.learn(ro, 0.1), head.learn(ro, 0.1)
        head.group.stop()
        out, _ = rank.communicate(timeout=60)
    finally:
        if head.group is not None:
            head.group.close()
        if rank.poll() is None:
            rank.kill()
    assert rank.returncode == 0, out
    assert "the head says stop after 1 updates" in out
    assert not np.array_equal(alone.params(), rule_of(cfg)[0].params())  # it learned
    np.testing.assert_allclose(head.params(), alone.params(), rtol=1e-5, atol=1e-6)
    assert s_head["grad_norm"] == pytest.approx(s_alone["grad_norm"], rel=1e-4)


@pytest.mark.parametrize("algo", ["ppo", "impala"])
def test_launch_with_two_learners_solves_cartpole(tmp_path, algo):
    run = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--algo", algo, "--learners", "2", "--seed", "1",
               "--plain", "--run-dir", str(run), timeout=400)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads((run / "summary.json").read_text())
    assert s["solved"] and s["eval_return_mean"] >= s["target_return"] and s["learners"] == 2
    log = (run / "logs" / "rank-1.log").read_text()
    # every update of the run was taken by both ranks
    assert f"the head says stop after {s['updates']} updates" in log, log


@pytest.mark.slow
def test_a_killed_rank_stops_the_run_and_a_resume_finishes_it(tmp_path):
    run = tmp_path / "run"
    args = ["--workers", "2", "--algo", "ppo", "--learners", "2", "--plain", "--seed", "2",
            "--target-return", "none", "--total-steps", "30000", "--checkpoint-every", "0.5",
            "--eval-episodes", "4"]
    code, out = launch_and_kill(run, args, "rank-1.log")
    assert code == 1, out
    lost = json.loads((run / "summary.json").read_text())
    assert lost["stop_reason"] == "learner_lost" and lost["final_checkpoint_written"], lost
    assert "a learner rank is gone (its connection closed" in lost["error"], lost["error"]
    assert lost["env_steps"] < 30_000
    resumed = cli("launch", "--resume", str(run), "--plain", "--workers", "2", timeout=300)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    s = json.loads((run / "summary.json").read_text())
    assert s["stop_reason"] == "total_steps" and s["env_steps"] >= 30_000, s
    assert s["updates"] > lost["updates"] and s["learners"] == 2
    assert s["resumed_from"] == lost["checkpoint"]
