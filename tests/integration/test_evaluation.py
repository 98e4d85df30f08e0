"""Evaluations spread over the workers: shares, their bookkeeping, periodic evaluations with
eval/* and best.pt, the final one in parallel, and the learner playing what no worker could."""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

from a3c.nn.models import build_model
from a3c.wire.protocol import EVAL, Episode
from envs import EnvInfo
from learner.a3c import A3CRule
from learner.evaluation import SHARE_SEED_STRIDE, Evaluator
from tests.helpers import ROOT, cli, config, free_port

OBS = gym.spaces.Box(-1, 1, (4,), np.float32)
ACT = gym.spaces.Discrete(2)


def evaluator(**flat) -> Evaluator:
    cfg = config(hidden=[8], **flat)
    torch.manual_seed(0)
    rule = A3CRule(build_model(cfg, OBS, ACT), cfg, EnvInfo(OBS, ACT, None, None))
    return Evaluator(cfg, rule, log=lambda text: None)


def test_shares_split_the_episodes_and_each_goes_out_once():
    e = evaluator()
    ev = e.start("final", [b"a", b"b", b"c"], 20, seed=100, env_steps=5, greedy=False)
    assert [s.episodes for s in ev.shares.values()] == [7, 7, 6] and ev.total == 20
    assert [s.seed for s in ev.shares.values()] == [100 + SHARE_SEED_STRIDE * i
                                                     for i in range(3)]
    msg = e.request(b"a", seq=9, run_id="r")
    assert msg.kind == EVAL and msg.seq == 9 and msg.body["episodes"] == 7
    np.testing.assert_array_equal(msg.tensors["params"], e.rule.params())
    assert e.request(b"a", seq=10, run_id="r") is None  # sent once
    assert e.request(b"zz", seq=1, run_id="r") is None  # holds no share
    assert e.busy() == {b"a"}  # b and c have not been asked yet
    # a report must answer what was asked: this evaluation, the right number of episodes
    assert not e.report(b"b", ev.id, [Episode(1.0, 3)] * 7)  # not sent to b
    assert not e.report(b"a", ev.id + 1, [Episode(1.0, 3)] * 7)
    assert not e.report(b"a", ev.id, [Episode(1.0, 3)] * 6)
    seven = [Episode(1.0, 3)] * 7
    assert e.report(b"a", ev.id, seven) and not e.report(b"a", ev.id, seven)
    e.request(b"b", 1, "r")
    e.progress(b"b", ev.id, 4)
    assert ev.played() == 11 and e.finished() is None  # b and c still open
    e.give_up({b"a", b"b"})  # c is gone
    assert set(ev.open_shares()) == {b"b"}
    e.report(b"b", ev.id, [Episode(2.0, 5)] * 7)
    assert e.finished() is ev and e.current is None
    assert len(ev.returns()) == 14  # c's six were given up, not invented


def test_the_snapshot_is_the_parameters_when_the_evaluation_began():
    e = evaluator()
    ev = e.start("periodic", [b"a"], 3, seed=0, env_steps=0, greedy=True)
    before = ev.params.copy()
    e.rule.flat.numpy()[:] += 1.0  # training goes on
    np.testing.assert_array_equal(ev.params, before)
    key = next(iter(ev.state))
    assert not torch.equal(ev.state[key], dict(e.rule.model.state_dict())[key])


def test_periodic_evaluations_fall_due_every_eval_every_steps_and_the_best_is_kept():
    e = evaluator(eval_every=1000, eval_every_episodes=2)
    assert not e.due(999) and e.due(1000)
    assert e.tick([b"a"], 1500, seed=0) is None and e.current is not None  # started
    assert not e.due(5000)  # one at a time
    e.request(b"a", 1, "r")
    e.report(b"a", e.current.id, [Episode(3.0, 1), Episode(5.0, 1)])
    ev = e.tick([b"a"], 1700, seed=0)
    assert ev is not None and ev.env_steps == 1500 and e.next_at == 2000
    assert e.is_best(ev) and e.best == 4.0
    e.tick([b"a"], 2100, seed=0)
    e.request(b"a", 2, "r")
    e.report(b"a", e.current.id, [Episode(1.0, 1), Episode(1.0, 1)])
    assert not e.is_best(e.tick([b"a"], 2200, seed=0))  # worse: best.pt stays


@pytest.mark.slow
def test_periodic_and_final_evaluations_run_on_the_workers(tmp_path):
    run_dir = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--plain", "--run-dir", str(run_dir), "--seed", "3",
               "--eval-every", "40000", "--eval-every-episodes", "4", timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["solved"] and s["eval_episodes"] == 20
    with (run_dir / "metrics.csv").open() as f:
        evals = [r for r in csv.DictReader(f) if r["eval/mean_return"]]
    assert evals and all(float(r["eval/episodes"]) == 4 for r in evals)
    best = max(float(r["eval/mean_return"]) for r in evals)
    assert s["best_eval"]["mean"] == pytest.approx(best, abs=1e-3)
    out = cli("eval", "--checkpoint", str(run_dir / "checkpoints" / "best.pt"), "--episodes",
              "2", "--json", check=True)
    assert json.loads(out.stdout)["episodes"] == 2
    # the final 20 episodes were played by the two workers, for the version the window's
    # reaching the target was confirmed at (that evaluation is the final one)
    logs = [(run_dir / "logs" / f"worker-{i}.log").read_text() for i in (0, 1)]
    played = [re.findall(r"evaluated version (\d+): (\d+) episodes", log) for log in logs]
    version = s["confirmations"][-1]["version"]
    final = [int(n) for lines in played for v, n in lines if int(v) == version]
    assert sorted(final) == [10, 10], played
    assert "the window of 20 training episodes reaching the target starts this evaluation" \
        in proc.stdout
    status = json.loads((run_dir / "status.json").read_text())
    assert status["state"] == "done" and status["sps"] is None  # no made-up rates at the end


def test_the_learner_plays_the_final_evaluation_when_no_worker_is_left(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "a3c.app.cli", "learner", "--bind", f"tcp://127.0.0.1:{free_port()}",
         "--run-dir", str(run_dir), "--time-limit", "0.5", "--eval-episodes", "6"],
        capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 of 6 episodes came from workers; playing 6 here" in proc.stdout
    assert json.loads((run_dir / "summary.json").read_text())["eval_episodes"] == 6


def test_an_envs_success_flag_reaches_episodes_metrics_and_the_summary(tmp_path):
    """An env's info["is_success"] (tests/memory_env.py's Recall: whether the judged answer is
    right, which is also when the return is 1) travels with each episode: episodes.csv's
    success column, charts/success_rate and eval/success_rate in metrics.csv, and the
    summary's eval_success_rate, each the same as the mean return of those episodes."""
    run_dir = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--plain", "--seed", "1",
               "--env", "tests.memory_env:Recall", "--env-kwargs", '{"cues": 2, "delay": 1}',
               "--total-steps", "30000", "--target-return", "none", "--eval-every", "5000",
               "--eval-every-episodes", "20", "--eval-episodes", "30", "--log-every", "0.2",
               "--bind", f"tcp://127.0.0.1:{free_port()}", "--run-dir", str(run_dir),
               timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with (run_dir / "episodes.csv").open() as f:
        episodes = list(csv.DictReader(f))
    assert len(episodes) > 500
    assert all(e["success"] == str(int(float(e["return"]) == 1.0)) for e in episodes)
    assert {e["success"] for e in episodes} == {"0", "1"}
    with (run_dir / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    train = [r for r in rows if r["charts/success_rate"]]
    assert train and all(float(r["charts/success_rate"]) == pytest.approx(
        float(r["charts/episodic_return"])) for r in train)
    evals = [r for r in rows if r["eval/success_rate"]]
    assert evals and all(float(r["eval/success_rate"]) == pytest.approx(
        float(r["eval/mean_return"])) for r in evals)
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["eval_episodes"] == 30
    assert s["eval_success_rate"] == pytest.approx(s["eval_return_mean"])
    assert "success in" in proc.stdout + proc.stderr


def test_success_is_read_only_from_the_envs_that_report_it():
    from a3c.acting.stepper import success_of

    info = {"is_success": np.array([True, False, False]),
            "_is_success": np.array([True, True, False])}
    assert [success_of(info, i) for i in range(3)] == [True, False, None]
    assert success_of({}, 0) is None
