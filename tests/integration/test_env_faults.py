"""A user's env that fails, over real processes: ``launch`` either finishes the job or stops
with one line naming the env's fault; nothing stalls silently and summary.json is written."""

from __future__ import annotations

import json

import pytest

from tests.helpers import cli

pytestmark = pytest.mark.slow

ENV = "tests.faulty_env:Faulty"


def launch(tmp_path, kwargs: str, *flags: str):
    run_dir = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--env", ENV, "--env-kwargs", kwargs, "--plain",
               "--run-dir", str(run_dir), "--seed", "3", *flags, timeout=180)
    summary = json.loads((run_dir / "summary.json").read_text())
    return proc, summary, run_dir


def test_an_env_that_raises_is_made_again_counted_and_said_once(tmp_path):
    proc, summary, _ = launch(tmp_path, '{"fault": "raise", "every": 400}',
                              "--total-steps", "40000")
    assert proc.returncode == 0, proc.stderr
    assert summary["stop_reason"] == "total_steps" and summary["env_steps"] >= 40000
    why = "ZeroDivisionError: division by zero (in step)"
    # every 400th step of a worker process: about 100 faults, each env made again
    assert summary["env_errors"] >= 50
    assert [f["why"] for f in summary["env_faults"]] == [why]
    assert proc.stderr.count(f"the env failed: {why}") == 1, proc.stderr
    assert "restarting" not in proc.stderr  # no worker process died for it
    assert f"env errors: {summary['env_errors']:,}" in proc.stdout
    assert summary["eval_episodes"] == 20  # the final evaluation played on through faults


def test_under_env_errors_fail_a_nan_reward_stops_the_run_with_its_line(tmp_path):
    proc, summary, run_dir = launch(tmp_path, '{"fault": "nan", "every": 300}',
                                    "--total-steps", "1000000", "--env-errors", "fail")
    assert proc.returncode == 1
    assert summary["stop_reason"] == "env_error" and summary["env_steps"] < 100_000
    assert summary["error"].endswith("a reward of NaN or Inf (in step)")
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1 and "a reward of NaN or Inf (in step) (--env-errors fail)" in lines[0]
    assert summary["final_checkpoint_written"] and list((run_dir / "checkpoints").glob("*.pt"))


def test_an_env_that_cannot_be_made_on_a_worker_stops_the_run_with_its_line(tmp_path):
    proc, summary, _ = launch(tmp_path, '{"fault": "construct_raises"}',
                              "--total-steps", "1000000")
    assert proc.returncode == 1
    assert summary["stop_reason"] == "env_error"
    assert "RuntimeError: the simulator licence server is unreachable (in its constructor)" \
        in summary["error"]
    assert "restarting" not in proc.stderr and proc.stderr.count("error: ") == 1, proc.stderr


def test_an_env_whose_reset_always_fails_stops_the_run_with_its_line(tmp_path):
    proc, summary, _ = launch(tmp_path, '{"fault": "reset_raises"}', "--total-steps", "1000000")
    assert proc.returncode == 1 and summary["stop_reason"] == "env_error"
    assert "ConnectionError: detail: port 4000 (in reset), 4 times in a row" in summary["error"]


def test_a_slow_step_shows_the_worker_slow_and_a_step_timeout_makes_it_an_env_error(tmp_path):
    # a 6 s step, twice the heartbeat timeout: the pulse keeps the worker known, shown slow
    proc, summary, run_dir = launch(tmp_path, '{"fault": "hang", "every": 2000, "seconds": 6}',
                                    "--total-steps", "30000", "--heartbeat-timeout", "3")
    assert proc.returncode == 0, proc.stderr
    assert "slow=" in proc.stdout and summary["env_errors"] == 0
    log = (run_dir / "logs" / "learner.log").read_text()
    assert "is slow: one env step has taken" in log and "forgot worker" not in log
    (tmp_path / "run").rename(tmp_path / "first")
    proc, summary, _ = launch(tmp_path, '{"fault": "hang", "every": 2000, "seconds": 30}',
                              "--total-steps", "30000", "--env-step-timeout", "2")
    assert proc.returncode == 0, proc.stderr
    assert [f["why"] for f in summary["env_faults"]] == [
        "no answer within --env-step-timeout 2s (in step)"]
    assert summary["wall_s"] < 25  # not the 30 s step: the timeout cut it
