"""Learning over real processes and real loopback TCP (seeded, budgeted, honest thresholds).

A3C is asynchronous, so a seed fixes the envs and initial weights but not the interleaving;
the budgets leave room for that: these runs typically need a fifth of them.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import ROOT, cli, free_port

pytestmark = pytest.mark.slow

BUDGET = ["--total-steps", "1500000"]  # env steps: a loaded machine is slower, not worse


def summary(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


def test_launch_two_workers_learns_cartpole(tmp_path):
    run_dir = tmp_path / "run"
    t0 = time.monotonic()
    proc = cli("launch", "--workers", "2", "--plain", "--seed", "3", "--run-dir", str(run_dir),
               "--bind", f"tcp://127.0.0.1:{free_port()}", "--target-return", "195", *BUDGET,
               timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert time.monotonic() - t0 < 180
    s = summary(run_dir)
    assert s["solved"] and s["confirmations"][-1]["window"] >= 195, s
    assert s["env_steps"] <= 1_500_000 and s["eval_episodes"] == 20
    assert s["eval_success_rate"] is None  # CartPole reports no info["is_success"]
    assert "solved: the evaluation of the final parameters" in proc.stdout


def test_hand_started_learner_and_workers_behave_like_launch(tmp_path):
    run_dir = tmp_path / "run"
    addr = f"tcp://127.0.0.1:{free_port()}"
    py = [sys.executable, "-m", "a3c.app.cli"]
    learner = subprocess.Popen([*py, "learner", "--bind", addr, "--run-dir", str(run_dir),
                                "--seed", "4", "--target-return", "195", *BUDGET],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               cwd=ROOT)
    workers = subprocess.Popen([*py, "worker", "--connect", addr, "--workers", "2"],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               cwd=ROOT)
    try:
        out, _ = learner.communicate(timeout=180)
        w_out, _ = workers.communicate(timeout=30)
    finally:
        for p in (learner, workers):
            if p.poll() is None:
                p.kill()
    assert learner.returncode == 0, out
    assert workers.returncode == 0, w_out  # both exited because the learner said stop
    assert w_out.count("learner says stop (target)") == 2, w_out
    s = summary(run_dir)
    assert s["solved"] and s["confirmations"][-1]["window"] >= 195, s
    assert (run_dir / "metrics.csv").is_file()
    assert (run_dir / "checkpoints" / "index.json").is_file()


def test_lstm_core_learns_cartpole(tmp_path):
    run_dir = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--plain", "--seed", "5", "--lstm", "--run-dir",
               str(run_dir), "--bind", f"tcp://127.0.0.1:{free_port()}", "--target-return",
               "195", *BUDGET, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = summary(run_dir)
    assert s["solved"] and s["confirmations"][-1]["window"] >= 195, s


def test_launch_restarts_a_killed_worker_and_still_solves(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "a3c.app.cli", "launch", "--workers", "2", "--plain", "--seed", "6",
         "--run-dir", str(run_dir), "--bind", f"tcp://127.0.0.1:{free_port()}",
         # a slow learning rate keeps the run going well past the restart (about 3 s)
         "--target-return", "475", "--lr", "1e-3", "--total-steps", "4000000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        victim = None
        deadline = time.monotonic() + 60
        while victim is None and time.monotonic() < deadline:
            try:
                status = json.loads((run_dir / "status.json").read_text())
            except (OSError, ValueError):
                status = {}
            if len(status.get("workers", [])) == 2 and status.get("env_steps", 0) > 0:
                victim = int(status["workers"][0]["pid"])
                victim_name = status["workers"][0]["name"]
            time.sleep(0.05)
        assert victim is not None, "workers never joined"
        os.kill(victim, signal.SIGKILL)
        out, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out + err
    assert "exited with -9; restarting" in err
    s = summary(run_dir)
    assert s["solved"], s
    logs = (run_dir / "logs" / "learner.log").read_text()
    # the killed worker's connection closed: forgotten at once; its restart keeps its name
    # and its slot (so its seeds)
    assert f"worker {victim_name} disconnected" in logs
    joins = re.findall(rf"worker {re.escape(victim_name)} joined \(slot (\d+)", logs)
    assert len(joins) == 2 and joins[0] == joins[1], logs
    assert logs.count("joined") == 3
    final = json.loads((run_dir / "status.json").read_text())["workers"]
    (again,) = [w for w in final if w["name"] == victim_name]
    assert again["pid"] != victim


def _wait_for_training(run_dir: Path, timeout: float = 60) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            status = json.loads((run_dir / "status.json").read_text())
            if status.get("env_steps", 0) > 0 and len(status.get("workers", [])) == 2:
                return status
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    raise AssertionError("training never started")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie is gone for our purposes
        return f.read().split()[2] != "Z"


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_to_launch_stops_everything_with_a_final_checkpoint(tmp_path, signum):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "a3c.app.cli", "launch", "--workers", "2", "--plain", "--run-dir",
         str(run_dir), "--bind", f"tcp://127.0.0.1:{free_port()}", "--target-return", "none",
         "--total-steps", "100000000", "--checkpoint-every", "1000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        status = _wait_for_training(run_dir)
        pids = [status["pid"]] + [int(w["pid"]) for w in status["workers"]]
        time.sleep(0.5)
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out + err
    s = summary(run_dir)
    assert s["stop_reason"] == "interrupted" and not s["solved"] and s["env_steps"] > 0
    assert Path(s["checkpoint"]).is_file()  # the final one (the periodic interval is 1000 s)
    assert not [p for p in pids if _alive(p)], "processes left behind"
    assert "Traceback" not in err


def test_launch_gives_up_loudly_after_max_restarts(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "a3c.app.cli", "launch", "--workers", "1", "--plain", "--run-dir",
         str(run_dir), "--bind", f"tcp://127.0.0.1:{free_port()}", "--max-restarts", "1",
         "--target-return", "none", "--total-steps", "100000000", "--time-limit", "120"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    killed: set[int] = set()
    try:
        deadline = time.monotonic() + 90
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                workers = json.loads((run_dir / "status.json").read_text())["workers"]
            except (OSError, ValueError, KeyError):
                workers = []
            for w in workers:
                pid = int(w["pid"])
                if pid not in killed and _alive(pid):
                    os.kill(pid, signal.SIGKILL)
                    killed.add(pid)
            time.sleep(0.05)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, out + err
    assert len(killed) == 2
    assert "died 2 times in 10 minutes" in err and "giving up" in err
    assert summary(run_dir)["stop_reason"] == "interrupted"  # the learner was stopped cleanly


def _bytes_per_update(run_dir: Path) -> float:
    import csv
    import statistics

    with (run_dir / "metrics.csv").open() as f:
        values = [float(r["transport/bytes_per_update"]) for r in csv.DictReader(f)
                  if r["transport/bytes_per_update"]]
    return statistics.median(values)


def test_float16_on_the_wire_halves_the_bytes_and_still_learns(tmp_path):
    per_update = {}
    for wire in ("float32", "float16"):
        run_dir = tmp_path / wire
        proc = cli("launch", "--workers", "2", "--plain", "--seed", "6", "--run-dir",
                   str(run_dir), "--bind", f"tcp://127.0.0.1:{free_port()}", "--wire-dtype",
                   wire, "--target-return", "195", "--eval-episodes", "0", *BUDGET,
                   timeout=180)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert summary(run_dir)["solved"]
        per_update[wire] = _bytes_per_update(run_dir)
    # gradients in and parameters out dominate the bytes of an update
    assert 0.45 < per_update["float16"] / per_update["float32"] < 0.6, per_update
