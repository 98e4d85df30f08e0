"""The zygote launch forks its learner and workers from (a3c.app.zygote): real forks of a real
zygote process, each child the ``a3c`` command it was asked for."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from a3c.app import zygote as zy
from a3c.app.cli import version
from tests.helpers import wait_for


def test_child_runs_the_command_with_its_exit_code_and_log(tmp_path: Path) -> None:
    z = zy.zygote()
    log = tmp_path / "a.log"
    ok = z.spawn(["--version"], str(log), None)
    assert ok.wait(30) == 0
    assert version() in log.read_text()
    bad = z.spawn(["no-such-command"], str(log), None)
    assert bad.wait(30) == 2  # argparse's usage error, as `a3c no-such-command` exits
    assert "invalid choice" in log.read_text()
    assert ok.pid != bad.pid and zy.zygote() is z  # the same warm zygote serves both


def test_child_reads_its_stdin_and_runs_in_the_zygotes_folder(tmp_path: Path,
                                                              monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "rel.yaml").write_text("env: Acrobot-v1\n")
    z = zy.zygote()
    assert z.cwd == str(tmp_path)
    log = tmp_path / "c.log"
    # a relative --config is found in the folder; --config - reads the bytes given
    assert z.spawn(["config", "--config", "rel.yaml"], str(log), None).wait(30) == 0
    assert z.spawn(["config", "--config", "-"], str(log), b"env: MountainCar-v0\n").wait(30) == 0
    text = log.read_text()
    assert "Acrobot-v1" in text and "MountainCar-v0" in text


def test_child_has_the_environment_of_the_request(tmp_path: Path, monkeypatch) -> None:
    z = zy.zygote()
    widths = {}
    for columns in (50, 200):  # argparse wraps --help to $COLUMNS
        monkeypatch.setenv("COLUMNS", str(columns))
        log = tmp_path / f"help-{columns}.log"
        assert zy.zygote() is z
        assert z.spawn(["learner", "--help"], str(log), None).wait(30) == 0
        widths[columns] = max(len(line) for line in log.read_text().splitlines())
    assert widths[50] < 80 < widths[200]  # the zygote itself started without COLUMNS (80)


def test_a_changed_import_path_gets_a_new_zygote(tmp_path: Path, monkeypatch) -> None:
    first = zy.zygote()
    monkeypatch.setenv("A3C_TEST_ZYGOTE", "1")
    assert zy.zygote() is first  # another variable: passed with each request
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    second = zy.zygote()
    assert second is not first and second.path == str(tmp_path)
    wait_for(lambda: first.proc.poll() is not None, 20, "the idle old one to close")


def test_killed_child_and_killed_zygote(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # a zygote of this test's own
    z = zy.zygote()
    log = tmp_path / "w.log"
    # a worker that waits for a learner that never comes: a long-lived child
    argv = ["worker", "--join", str(tmp_path / "no-run"), "--give-up-after", "600"]
    child = z.spawn(argv, str(log), None)
    assert child.poll() is None
    wait_for(lambda: os.getsid(child.pid) == child.pid, 20, "a session of its own")
    child.send_signal(signal.SIGKILL)
    assert child.wait(30) == -signal.SIGKILL
    other = z.spawn(argv, str(log), None)
    wait_for(lambda: log.exists() and "waiting for the learner" in log.read_text(), 20,
             "the worker to wait")
    os.kill(z.proc.pid, signal.SIGKILL)
    # its child got SIGTERM with its parent's death; its code is lost with the zygote
    assert other.wait(30) == zy.ZygoteChild.LOST
    assert not z.alive()
    assert zy.zygote() is not z  # the next launch gets a live one
    with pytest.raises(OSError, match="zygote"):
        z.spawn(argv, str(log), None)


def test_launch_with_a_dead_zygote_says_so_in_one_line(tmp_path: Path, capsys) -> None:
    from a3c.app import cli
    from a3c.app.launcher import Launcher

    run_dir = tmp_path / "run"
    argv = ["--workers", "2", "--run-dir", str(run_dir), "--bind", "tcp://127.0.0.1:*"]
    launcher = Launcher(cli.resolved(cli.launch_parser(argv).parse_args(argv)))
    launcher.forks.proc.kill()
    launcher.forks.proc.wait()
    assert launcher.run_all(signals=False) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "zygote" in err[0] and "Traceback" not in err[0], err
    assert not run_dir.exists()  # the folder it made for the run is gone


def test_a_worker_that_never_joined_is_stopped_at_once_when_the_learner_exits(
        tmp_path: Path, monkeypatch) -> None:
    """Worker 1 waits for a learner that never comes (another run folder); the run ends
    without it. The joined worker is told to stop by the learner; the other is sent SIGTERM
    when the learner exits, not after the grace the joined ones get (made 120 s here)."""
    import dataclasses
    import time

    from a3c.app import cli
    from a3c.app import launcher as launcher_module
    from a3c.app.launcher import Launcher

    monkeypatch.setattr(launcher_module, "WORKER_GRACE_S", 120.0)
    run_dir = tmp_path / "run"
    argv = ["--workers", "2", "--run-dir", str(run_dir), "--bind", "tcp://127.0.0.1:*",
            "--plain", "--total-steps", "2000", "--target-return", "none",
            "--eval-episodes", "0"]
    launcher = Launcher(cli.resolved(cli.launch_parser(argv).parse_args(argv)))
    lonely = launcher.workers[1]
    launcher.workers[1] = dataclasses.replace(lonely, argv=[
        f"--join={tmp_path / 'elsewhere'}" if a.startswith("--join=") else a
        for a in lonely.argv])
    assert launcher.workers[1].argv != lonely.argv
    t0 = time.monotonic()
    assert launcher.run_all(signals=False) == 0
    assert time.monotonic() - t0 < 60  # not the 120 s grace
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["stop_reason"] == "total_steps", s
    status = json.loads((run_dir / "status.json").read_text())
    assert [w["name"] for w in status["workers"]] == [launcher.names[0]], status
    assert launcher.workers[1].proc is not None and launcher.workers[1].proc.returncode == 0
    assert "waiting for the learner" in (run_dir / "logs" / "worker-1.log").read_text()
