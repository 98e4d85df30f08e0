"""Runs on one machine never mix: launch binds a port of its own unless told, its workers join
only its own learner, and a start that fails says why in one line and leaves nothing behind."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time

import pytest

from tests.helpers import ROOT, cli


def no_traceback(proc) -> None:
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout


@pytest.mark.slow
def test_two_launches_at_once_each_train_with_their_own_two_workers(tmp_path):
    procs = {}
    for algo in ("a3c", "ppo"):  # no --bind: before, both bound 5555 and shared workers
        procs[algo] = subprocess.Popen(
            [sys.executable, "-m", "a3c.app.cli", "launch", "--workers", "2", "--plain", "--algo",
             algo, "--run-dir", str(tmp_path / algo), "--eval-episodes", "0"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    outputs = {algo: p.communicate(timeout=300) for algo, p in procs.items()}
    endpoints = set()
    for algo, p in procs.items():
        assert p.returncode == 0, outputs[algo]
        run = tmp_path / algo
        summary = json.loads((run / "summary.json").read_text())
        assert summary["solved"] and summary["algo"] == algo, summary
        log = (run / "logs" / "learner.log").read_text()
        joined = re.findall(r"worker (\S+) joined", log)
        # exactly its own two workers, named by its own launcher (host-launcherpid-index)
        assert sorted(joined) == [f"{socket.gethostname()}-{p.pid}-{i}" for i in (0, 1)], log
        assert "rejoined" not in log
        endpoints.add(json.loads((run / "status.json").read_text())["endpoint"])
    assert len(endpoints) == 2  # two ports, chosen by the learners


def test_a_busy_bind_fails_at_once_in_one_line_and_writes_nothing(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        t0 = time.monotonic()
        proc = cli("launch", "--workers", "2", "--bind", f"tcp://127.0.0.1:{port}", "--run-dir",
                   str(tmp_path / "r"), timeout=60)
        elapsed = time.monotonic() - t0
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert f"address tcp://127.0.0.1:{port} is already in use" in proc.stderr
    assert elapsed < 20  # no learner or worker started (before: workers joined elsewhere)
    assert not (tmp_path / "r").exists()
    no_traceback(proc)


def test_a_learner_that_fails_to_start_leaves_no_run_folder(tmp_path):
    # the launcher cannot see this spec is bad (it imports no env module); the learner can
    proc = cli("launch", "--workers", "2", "--env", "no_such_module_xyz:Env", "--run-dir",
               str(tmp_path / "r"), timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "error: --env no_such_module_xyz:Env: cannot import no_such_module_xyz: No module named "
        "'no_such_module_xyz'"]
    assert not (tmp_path / "r").exists()
    no_traceback(proc)


def test_a_joining_worker_waits_for_a_live_learner_of_its_run_folder(tmp_path):
    from a3c.errors import UserError
    from a3c.runs.folder import await_learner, process_start

    run = tmp_path / "run"
    run.mkdir()
    with pytest.raises(UserError, match="no learner listened"):
        await_learner(str(run), 0.3, lambda text: None)
    status = {"host": socket.gethostname(), "pid": 2 ** 22 + 7, "endpoint": "tcp://*:5999",
              "run_id": "abc"}  # a dead learner's status (a run resumed, or crashed)
    (run / "status.json").write_text(json.dumps(status))
    with pytest.raises(UserError, match="no learner listened"):
        await_learner(str(run), 0.3, lambda text: None)
    # a restarted container's old learner had the same pid as a live process now: its start
    # time tells them apart (the restarted container's workers joined the dead learner's port)
    started = process_start(os.getpid())
    assert started is not None
    (run / "status.json").write_text(json.dumps({**status, "pid": os.getpid(),
                                                 "pid_start": started - 1}))
    with pytest.raises(UserError, match="no learner listened"):
        await_learner(str(run), 0.3, lambda text: None)
    for start in (started, None):  # the live process itself (or a status without the field)
        (run / "status.json").write_text(json.dumps({**status, "pid": os.getpid(),
                                                     "pid_start": start}))
        assert await_learner(str(run), 0.3, lambda text: None) == ("tcp://127.0.0.1:5999",
                                                                   "abc")


@pytest.mark.slow
def test_a_joining_worker_refuses_the_welcome_of_another_run(tmp_path, port):
    """The worker's run folder names run 'not-this-run' at an address where another run's
    learner answers: the worker refuses its welcome and gives up, and trains nothing."""
    learner = subprocess.Popen(
        [sys.executable, "-m", "a3c.app.cli", "learner", "--bind", f"tcp://127.0.0.1:{port}",
         "--run-dir", str(tmp_path / "other"), "--target-return", "none", "--eval-episodes",
         "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "other" / "status.json").exists():
            assert time.monotonic() < deadline and learner.poll() is None
            time.sleep(0.05)
        other = json.loads((tmp_path / "other" / "status.json").read_text())["run_id"]
        mine = tmp_path / "mine"
        mine.mkdir()
        (mine / "status.json").write_text(json.dumps({
            "host": socket.gethostname(), "pid": os.getpid(), "run_id": "not-this-run",
            "endpoint": f"tcp://127.0.0.1:{port}"}))
        proc = cli("worker", "--join", str(mine), "--give-up-after", "3", timeout=60)
        status = json.loads((tmp_path / "other" / "status.json").read_text())
    finally:
        learner.terminate()
        learner.wait(30)
    assert proc.returncode == 2 and "giving up" in proc.stderr, proc.stderr
    assert f"refused the welcome of run {other}: this worker belongs to run not-this-run" \
        in proc.stderr
    assert status["env_steps"] == 0 and status["updates"] == 0
