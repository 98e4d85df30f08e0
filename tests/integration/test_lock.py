"""One learner per run folder (issue: a second --resume while the first ran mixed the
index, ran metrics.csv backwards and left whichever summary finished last), and a resume
trims the rows written after its checkpoint."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from a3c.errors import UserError
from a3c.runs.folder import LOCK, RunLock, trim_rows
from tests.helpers import ROOT, checkpoint_entries, free_port, wait_for


def test_a_held_folder_is_refused_and_a_released_one_taken(tmp_path):
    said = []
    first = RunLock.acquire(tmp_path, said.append)
    with pytest.raises(UserError, match=f"in use by the learner with pid {os.getpid()} on host "
                                        f"{socket.gethostname()}"):
        RunLock.acquire(tmp_path, said.append)
    first.release()
    RunLock.acquire(tmp_path, said.append).release()
    assert said == []  # a clean release leaves nothing stale


def test_the_stale_lock_of_a_dead_learner_is_taken_over_with_a_message(tmp_path):
    (tmp_path / LOCK).write_text(json.dumps({"host": socket.gethostname(), "pid": 999999,
                                             "since": "2026-12-01 10:00:00"}))
    said = []
    lock = RunLock.acquire(tmp_path, said.append)
    assert len(said) == 1 and "took over the stale lock" in said[0] and "999999" in said[0]
    assert json.loads((tmp_path / LOCK).read_text())["pid"] == os.getpid()
    lock.release()


def test_a_lock_of_another_host_counts_as_live_while_it_is_refreshed(tmp_path):
    (tmp_path / LOCK).write_text(json.dumps({"host": "node-7", "pid": 42}))
    with pytest.raises(UserError, match="node-7 .* refreshed 0s ago"):
        RunLock.acquire(tmp_path, lambda text: None)
    old = time.time() - 120
    os.utime(tmp_path / LOCK, (old, old))
    said = []
    RunLock.acquire(tmp_path, said.append).release()
    assert "took over the stale lock" in said[0] and "node-7" in said[0]


def test_trim_rows_keeps_what_the_checkpoint_covers(tmp_path):
    f = tmp_path / "metrics.csv"
    f.write_text("wall_s,env_steps,updates\n1.0,10,1\n2.0,20,2\n3.0,30,3\n4.0,4")  # cut short
    assert trim_rows(f, 20) == 2
    assert f.read_text() == "wall_s,env_steps,updates\n1.0,10,1\n2.0,20,2\n"
    assert trim_rows(f, 20) == 0


PY = [sys.executable, "-m", "a3c.app.cli"]


@pytest.mark.slow
def test_a_second_learner_on_a_live_run_folder_is_refused(tmp_path):
    run_dir = tmp_path / "run"
    first = subprocess.Popen(
        [*PY, "learner", "--bind", f"tcp://127.0.0.1:{free_port()}", "--run-dir", str(run_dir),
         "--checkpoint-every", "0.3"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, cwd=ROOT)
    try:
        wait_for(lambda: checkpoint_entries(run_dir), 60, "a checkpoint")
        second = subprocess.run(
            [*PY, "learner", "--resume", str(run_dir), "--bind",
             f"tcp://127.0.0.1:{free_port()}"], capture_output=True, text=True, cwd=ROOT,
            timeout=60)
        assert second.returncode == 2 and "Traceback" not in second.stderr
        assert second.stderr.strip().splitlines() == [
            f"error: run folder {run_dir} is in use by the learner with pid {first.pid} on host "
            f"{socket.gethostname()} (since "
            f"{json.loads((run_dir / LOCK).read_text())['since']}); two learners would mix its "
            "checkpoints and metrics (stop that one first, or resume a copy of the folder)"]
        entries = checkpoint_entries(run_dir)
        assert [e["updates"] for e in entries] == sorted(e["updates"] for e in entries)
        first.send_signal(signal.SIGKILL)  # dies holding the lock: the kernel drops the flock
        first.wait(10)
        third = subprocess.run(
            [*PY, "learner", "--resume", str(run_dir), "--bind",
             f"tcp://127.0.0.1:{free_port()}", "--time-limit", "0.01", "--eval-episodes", "0"],
            capture_output=True, text=True, cwd=ROOT, timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
    assert third.returncode == 0, third.stdout + third.stderr
    assert f"took over the stale lock of the learner with pid {first.pid}" in third.stdout
    assert (run_dir / LOCK).read_text() == ""  # released cleanly
