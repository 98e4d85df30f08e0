"""Faults over real processes: a learner killed and resumed, damaged checkpoints on resume."""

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

from a3c.runs.checkpoint import CKPT_NAME, checkpoint_files
from tests.helpers import ROOT, checkpoint_entries, free_port, status_of, wait_for

pytestmark = pytest.mark.slow

PY = [sys.executable, "-m", "a3c.app.cli"]


def test_learner_killed_then_resumed_is_rejoined_by_the_same_workers(tmp_path):
    run_dir = tmp_path / "run"
    addr = f"tcp://127.0.0.1:{free_port()}"
    learner = subprocess.Popen(
        [*PY, "learner", "--bind", addr, "--run-dir", str(run_dir), "--seed", "7",
         "--lr", "3e-3", "--checkpoint-every", "0.3", "--total-steps", "5000000"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    workers = subprocess.Popen([*PY, "worker", "--connect", addr, "--workers", "2"],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               cwd=ROOT)
    resumed = None
    try:
        wait_for(lambda: status_of(run_dir).get("env_steps", 0) > 60_000
                   and len(checkpoint_entries(run_dir)) >= 2, 60, "training and checkpoints")
        learner.send_signal(signal.SIGKILL)
        learner.wait(10)
        killed_at = time.monotonic()
        last = checkpoint_entries(run_dir)[-1]
        # a kill between a checkpoint's (atomic) write and its index update leaves a complete
        # file newer than the index's newest: the resume indexes it and starts from it
        newest = checkpoint_files(run_dir / "checkpoints")[-1]
        resumed = subprocess.Popen([*PY, "learner", "--resume", str(run_dir)],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                   cwd=ROOT)
        out, _ = resumed.communicate(timeout=160)
        w_out, _ = workers.communicate(timeout=30)
    finally:
        for p in (learner, workers, resumed):
            if p is not None and p.poll() is None:
                p.kill()
    assert resumed.returncode == 0, out
    assert workers.returncode == 0, w_out  # never restarted: they exit when told to stop
    assert w_out.count("lost the connection to the learner") >= 2, w_out
    assert w_out.count("rejoined run") == 2 and w_out.count("learner says stop (target)") == 2
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["solved"] and summary["resumed_from"].endswith(newest.name)
    if newest.name != last["file"]:
        assert f"indexed {newest.name}, a complete checkpoint whose index update" in out, out
    # counters continued from the checkpoint
    newest_updates = int(CKPT_NAME.fullmatch(newest.name).group(1))
    assert summary["updates"] > newest_updates >= last["updates"]
    # the rows written between the checkpoint and the kill were dropped on resume: env steps
    # never go backwards in metrics.csv or episodes.csv
    for name in ("metrics.csv", "episodes.csv"):
        steps = [int(r.split(",")[1]) for r in (run_dir / name).read_text().splitlines()[1:]]
        assert steps == sorted(steps), name
    # both surviving workers (same processes) came back to the resumed learner
    times = [float(t) for t in re.findall(r"\[\s*([\d.]+)s\]: worker \S+ (?:re)?joined", out)]
    listening = float(re.search(r"\[\s*([\d.]+)s\]: run \w+ listening", out).group(1))
    assert len(times) == 2, out
    rejoin_s = max(times) - listening
    print(f"\nreconnect after learner restart: {rejoin_s:.3f}s after it listened; "
          f"{time.monotonic() - killed_at:.1f}s from the kill to the end of the run")
    assert rejoin_s < 5.0


def test_resume_sets_a_truncated_checkpoint_aside_and_uses_the_previous(tmp_path):
    run_dir = tmp_path / "run"
    first = subprocess.run(
        [*PY, "launch", "--workers", "1", "--plain", "--run-dir", str(run_dir), "--bind",
         f"tcp://127.0.0.1:{free_port()}", "--target-return", "none", "--total-steps", "40000",
         "--checkpoint-every", "0.2", "--eval-episodes", "0"],
        capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert first.returncode == 0, first.stdout + first.stderr
    entries = checkpoint_entries(run_dir)
    assert len(entries) >= 2
    newest = run_dir / "checkpoints" / entries[-1]["file"]
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])
    proc = subprocess.run(
        [*PY, "launch", "--workers", "1", "--plain", "--resume", str(run_dir),
         "--total-steps", "60000"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    log = (run_dir / "logs" / "learner.log").read_text()
    assert f"checkpoint {newest} is unusable" in log
    assert f"resumed from {run_dir / 'checkpoints' / entries[-2]['file']}" in log
    assert newest.with_name(newest.name + ".damaged").exists()
    assert all(e["file"] != newest.name for e in checkpoint_entries(run_dir))
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["env_steps"] >= 60000 and summary["stop_reason"] == "total_steps"
    assert os.path.basename(summary["resumed_from"]) == entries[-2]["file"]


def test_a2c_barrier_goes_on_when_a_worker_is_killed(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [*PY, "launch", "--workers", "2", "--plain", "--algo", "a2c", "--seed", "3",
         "--run-dir", str(run_dir), "--bind", f"tcp://127.0.0.1:{free_port()}",
         "--sync-timeout", "0.5", "--heartbeat-timeout", "3", "--lr", "3e-3",
         "--target-return", "475", "--total-steps", "5000000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        status = wait_for(lambda: (s := status_of(run_dir)).get("updates", 0) > 50
                            and len(s.get("workers", [])) == 2 and s, 60, "a2c training")
        os.kill(int(status["workers"][0]["pid"]), signal.SIGKILL)
        out, err = proc.communicate(timeout=170)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out + err
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["solved"], summary
    # the socket monitor saw the connection close: the worker was forgotten at once, not
    # after --heartbeat-timeout of silence, so the barrier never waited for it
    log = (run_dir / "logs" / "learner.log").read_text()
    assert f"worker {status['workers'][0]['name']} disconnected" in log, log
    assert "forgot worker" not in log


def test_resume_auto_starts_a_run_then_resumes_it_after_a_kill(tmp_path):
    """The command a container restart policy (or a requeued batch job) runs again as it is:
    the first start makes the run, the restart after a SIGKILL of the whole process group
    resumes it from its checkpoint instead of refusing the folder or starting over."""
    run_dir = tmp_path / "runs" / "job"
    cmd = [*PY, "launch", "--workers", "1", "--plain", "--seed", "3", "--run-dir", str(run_dir),
           "--resume", "auto", "--bind", f"tcp://127.0.0.1:{free_port()}",
           "--target-return", "none", "--total-steps", "150000", "--checkpoint-every", "0.3"]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             cwd=ROOT, start_new_session=True)
    try:
        wait_for(lambda: len(checkpoint_entries(run_dir)) >= 2, 90, "two checkpoints")
        os.killpg(first.pid, signal.SIGKILL)
        first.wait(10)
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)
    assert not (run_dir / "summary.json").exists()  # killed, not finished
    last = checkpoint_entries(run_dir)[-1]
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=180)
    out = again.stdout + again.stderr
    assert again.returncode == 0, out
    summary = json.loads((run_dir / "summary.json").read_text())
    # the newest checkpoint at the kill (a file written just before it may not be indexed yet)
    resumed = Path(summary["resumed_from"])
    assert resumed.parent == run_dir / "checkpoints" and resumed.name >= last["file"], out
    assert summary["env_steps"] >= 150_000 and summary["updates"] > last["updates"]


def test_resume_auto_needs_a_run_dir(tmp_path):
    proc = subprocess.run([*PY, "launch", "--workers", "1", "--resume", "auto"],
                          capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "--resume auto needs --run-dir" in proc.stderr
    assert not (tmp_path / "runs").exists()


def test_a_signal_during_the_final_evaluation_still_writes_the_summary(tmp_path):
    """Ctrl-C (or a tuner's SIGTERM) while the final evaluation plays: the learner skips the
    rest of it and writes summary.json all the same."""
    run_dir = tmp_path / "run"
    launch = subprocess.Popen(
        [*PY, "launch", "--workers", "2", "--plain", "--run-dir", str(run_dir),
         "--target-return", "30", "--eval-episodes", "5000", "--seed", "3",
         # the window alone stops it: a confirmation would play these 5000 episodes first
         "--stop-on", "window"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        wait_for(lambda: status_of(run_dir).get("state") == "evaluating", 120,
                 "the final evaluation")
        launch.send_signal(signal.SIGTERM)
        out, _ = launch.communicate(timeout=60)
    finally:
        if launch.poll() is None:
            launch.kill()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["solved"] and summary["stop_reason"] == "target", out
    assert summary["eval_episodes"] == 0 and summary["final_checkpoint_written"]
    assert "the final evaluation was interrupted" in (run_dir / "logs" / "learner.log").read_text()
