"""a3c tune over real runs and a real SQLite study: pruning, a killed study resumed by the same
command, two processes on one study, and the written config run by launch --config."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from a3c.app.tune import retried_from
from a3c.config.settings import flat_values
from tests.helpers import ROOT, cli, wait_for

optuna = pytest.importorskip("optuna", reason="the tune extra is not installed")
pytestmark = pytest.mark.slow

# CartPole's preset with one learning rate that learns and one that cannot: a median pruner
# must stop the trials that drew the second once one trial of the first is complete
SPACE = {"lr": {"choices": [0.02, 1.0e-7]}, "entropy_coef": {"low": 0.001, "high": 0.02}}


def tune_args(tmp_path, *extra: str) -> list[str]:
    space = tmp_path / "space.yaml"
    space.write_text(yaml.safe_dump(SPACE))
    return ["tune", "--env", "CartPole-v1", "--algo", "a3c", "--total-steps", "40000",
            "--eval-every", "4000", "--eval-episodes", "5", "--space", str(space),
            "--study-name", "s", "--study-dir", str(tmp_path / "study"),
            "--storage", f"sqlite:///{tmp_path / 'study.db'}", *extra]


def trials(tmp_path):
    study = optuna.load_study(study_name="s", storage=f"sqlite:///{tmp_path / 'study.db'}")
    return study.get_trials(deepcopy=False)


def states(ts) -> list[str]:
    return [t.state.name for t in ts]


def test_a_study_prunes_writes_a_config_that_launch_runs_and_ranks_its_settings(tmp_path):
    # (pruning from the second evaluation: the hopeless 40k-step runs make only a few)
    proc = cli(*tune_args(tmp_path, "--trials", "5", "--sampler-seed", "3", "--prune-warmup", "1",
                          "--output", str(tmp_path / "best.yaml")), timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    ts = trials(tmp_path)
    assert states(ts).count("COMPLETE") + states(ts).count("PRUNED") == 5
    assert "PRUNED" in states(ts) and "COMPLETE" in states(ts)
    # a pruned trial's run was stopped cleanly (SIGTERM, maybe inside its final evaluation):
    # a final checkpoint and a summary
    pruned = [t for t in ts if t.state.name == "PRUNED"]
    for t in pruned:
        summary = json.loads((tmp_path / "study" / f"trial-{t.number:04d}" / "seed-1" /
                              "summary.json").read_text())
        assert summary["final_checkpoint_written"] and summary["env_steps"] <= 41_000
    # a trial that drew the learning rate that cannot learn never ranks first
    best_hopeless = max((t.value or 0.0) for t in ts if t.params["lr"] == 1.0e-7)
    assert best_hopeless < max(t.value for t in ts if t.state.name == "COMPLETE"
                               and t.params["lr"] == 0.02)
    best = yaml.safe_load((tmp_path / "best.yaml").read_text())
    assert best["env"] == "CartPole-v1" and best["algo"] == "a3c" and best["lr"] == 0.02
    complete = [t for t in ts if t.state.name == "COMPLETE"]
    if len(complete) >= 2:
        assert "tune: importance lr" in proc.stdout
    else:
        assert "tune: no importances" in proc.stdout
    # each trial's runs are real run folders
    for t in ts:
        assert (tmp_path / "study" / f"trial-{t.number:04d}" / "seed-1" / "config.yaml").exists()
    run = cli("launch", "--workers", "2", "--plain", "--config", str(tmp_path / "best.yaml"),
              "--run-dir", str(tmp_path / "final"), timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    ran = flat_values(yaml.safe_load((tmp_path / "final" / "config.yaml").read_text()))
    assert ran["lr"] == 0.02 and ran["entropy_coef"] == best["entropy_coef"]
    assert '"solved": true' in (tmp_path / "final" / "summary.json").read_text()


def test_a_killed_study_is_resumed_by_the_same_command_and_its_trial_retried(tmp_path):
    args = [sys.executable, "-m", "a3c.app.cli", *tune_args(tmp_path, "--trials", "3",
                                                          "--sampler-seed", "1")]
    first = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True)
    try:
        wait_for(lambda: (tmp_path / "study" / "trial-0001" / "seed-1" / "status.json").exists(),
                 120, "the second trial's run")
        first.send_signal(signal.SIGKILL)
        first.wait(10)
    finally:
        if first.poll() is None:
            first.kill()
    # the killed tuner's runs stop with it (SIGTERM from the kernel: they checkpoint and go)
    wait_for(lambda: not _runs_alive(tmp_path), 60, "the killed study's runs to stop")
    assert "RUNNING" in states(trials(tmp_path))
    time.sleep(16)  # past the heartbeat's grace: the running trial is the dead process's
    proc = cli(*tune_args(tmp_path, "--trials", "3", "--sampler-seed", "1"), timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    ts = trials(tmp_path)
    failed = [t for t in ts if t.state.name == "FAIL"]
    assert len(failed) == 1 and failed[0].number == 1
    retried = [t for t in ts if retried_from(t) == 1]
    assert retried and retried[0].params == failed[0].params
    assert retried[0].state.name in ("COMPLETE", "PRUNED")
    assert states(ts).count("COMPLETE") + states(ts).count("PRUNED") == 3


def _runs_alive(tmp_path) -> bool:
    out = subprocess.run(["pgrep", "-f", str(tmp_path / "study")], capture_output=True,
                         text=True).stdout.split()
    return any(int(pid) != os.getpid() for pid in out)


def test_two_tune_processes_share_one_sqlite_study(tmp_path):
    args = [sys.executable, "-m", "a3c.app.cli", *tune_args(tmp_path, "--trials", "4")]
    procs = [subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    ts = trials(tmp_path)
    finished = [t for t in ts if t.state.name in ("COMPLETE", "PRUNED")]
    assert 4 <= len(finished) <= 5  # the second process may start one as the first ends
    assert len({t.user_attrs["pid"] for t in finished}) == 2  # both processes ran trials
    assert len({t.number for t in ts}) == len(ts)


def test_tune_refuses_bad_input_in_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"epochs": {"choices": [1, 2]}}))
    proc = cli("tune", "--algo", "a3c", "--space", str(bad), "--study-dir", str(tmp_path / "x"))
    assert proc.returncode == 2 and proc.stderr.strip() == (
        f"error: {bad} sets 'epochs', which a3c does not read"), proc.stderr
    proc = cli("tune", "--algo", "a3c", "--show-space")
    assert proc.returncode == 0 and proc.stdout.startswith("lr ")
    proc = cli("tune", "--env", "CartPol-v1", "--study-dir", str(tmp_path / "y"))
    assert proc.returncode == 2 and "CartPol-v1" in proc.stderr
    proc = cli("tune", "--storage", "nonsense://x", "--study-dir", str(tmp_path / "z"))
    assert proc.returncode == 2 and proc.stderr.strip().startswith(
        "error: --storage nonsense://x: "), proc.stderr


def test_the_python_api_runs_a_study_and_returns_its_best_trial(tmp_path):
    from a3c import tune

    space = tmp_path / "space.yaml"
    space.write_text(yaml.safe_dump({"lr": {"choices": [0.02]}}))
    result = tune("CartPole-v1", "a3c", trials=2, total_steps=20_000, eval_episodes=3,
                  space=str(space), study_dir=str(tmp_path / "study"),
                  storage=f"sqlite:///{tmp_path / 'api.db'}", study_name="api")
    assert result.params == {"lr": 0.02} and result.value > 0
    assert yaml.safe_load(result.config.read_text())["lr"] == 0.02
    assert len(result.study.trials) == 2
    with pytest.raises(Exception, match="unknown option 'trails'.*did you mean trials"):
        tune("CartPole-v1", "a3c", trails=2)
