"""A full disk never costs a run its checkpoints (issue: a failed checkpoint write killed the
learner): a failed write is logged and counted, the previous checkpoint stays intact and
indexed, training goes on and retries; only failures that persist past --checkpoint-retries
stop the run, cleanly."""

from __future__ import annotations

import errno
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import a3c.runs.checkpoint as ckpt_mod
from a3c.nn.models import build_model, signature_extra
from a3c.nn.params import model_signature
from a3c.runs.checkpoint import load_checkpoint
from a3c.runs.folder import RunDir
from envs import env_info
from learner.a3c import A3CRule
from learner.run import LearnerRun
from learner.stoprules import StopRules
from tests.helpers import ROOT, checkpoint_entries, config, free_port, status_of, wait_for


def learner_run(tmp_path: Path, lines: list[str], **kw) -> LearnerRun:
    torch.manual_seed(0)
    cfg = config(env="CartPole-v1", hidden=[16], **kw)
    info = env_info(cfg.env)
    model = build_model(cfg, info.observation_space, info.action_space)
    sig = model_signature(model, signature_extra(cfg, info.observation_space, info.action_space))
    folder = RunDir(tmp_path / "run")
    folder.create("")
    return LearnerRun(folder, cfg, A3CRule(model, cfg, info), sig, StopRules(cfg.stop, None),
                      log=lines.append)


def test_an_injected_write_error_keeps_the_last_checkpoint_and_is_retried(tmp_path,
                                                                         monkeypatch):
    lines: list[str] = []
    run = learner_run(tmp_path, lines, checkpoint_retries=3)
    good = run.checkpoint()
    assert good is not None
    index_before = (good.parent / "index.json").read_bytes()
    real_write = ckpt_mod.atomic_write

    def full_disk(path, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ckpt_mod, "atomic_write", full_disk)
    run.counters.updates = 5
    assert run.checkpoint() is None and run.checkpoint() is None
    assert run.stop.reason is None and run.counters.write_failures["checkpoint"] == 2
    assert "No space left on device" in lines[-1] and str(good) in lines[-1]
    assert (good.parent / "index.json").read_bytes() == index_before
    assert load_checkpoint(run.folder.path).path == good  # intact, still the newest
    monkeypatch.setattr(ckpt_mod, "atomic_write", real_write)
    run.counters.updates = 9
    again = run.checkpoint()  # the disk has room again: the next interval writes
    assert again is not None and load_checkpoint(run.folder.path).path == again
    assert run.failed_in_a_row == 0
    monkeypatch.setattr(ckpt_mod, "atomic_write", full_disk)
    for _ in range(3):
        run.checkpoint()
    assert run.stop.reason == "checkpoint_failed"  # three in a row: the bound
    assert load_checkpoint(run.folder.path).path == again


def can_mount_tmpfs(where: Path) -> bool:
    where.mkdir(parents=True, exist_ok=True)
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(where)],
                        capture_output=True).returncode == 0
    return ok


def fill(disk: Path) -> Path:
    """Take every free byte of ``disk``."""
    filler = disk / "filler"
    try:
        with open(filler, "ab") as f:
            while True:
                f.write(b"\0" * 65536)
                f.flush()
    except OSError as e:
        assert e.errno == errno.ENOSPC
    assert shutil.disk_usage(disk).free < 65536
    return filler


@pytest.fixture
def small_disk(tmp_path):
    disk = tmp_path / "disk"
    if not can_mount_tmpfs(disk):
        pytest.skip("cannot mount a tmpfs here (not root, or no mount namespace); the "
                    "injected write error test covers the same code")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def launch_on(run_dir: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "a3c.app.cli", "launch", "--workers", "1", "--env", "CartPole-v1",
         "--bind", f"tcp://127.0.0.1:{free_port()}", "--run-dir", str(run_dir),
         "--total-steps", "100000000", "--target-return", "1000000", "--eval-episodes", "2",
         "--checkpoint-every", "0.3", "--log-every", "0.2", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
    )


@pytest.mark.slow
def test_a_full_tmpfs_for_a_while_loses_nothing_and_training_goes_on(small_disk):
    run_dir = small_disk / "run"
    proc = launch_on(run_dir, "--time-limit", "12", "--checkpoint-retries", "1000")
    try:
        wait_for(lambda: len(checkpoint_entries(run_dir)) >= 2, 60, "checkpoints")
        filler = fill(small_disk)
        full_at = status_of(run_dir).get("env_steps", 0)
        time.sleep(2.5)  # about 8 checkpoint intervals on a full disk
        during = checkpoint_entries(run_dir)
        for e in during:  # what the index names is whole
            load_checkpoint(run_dir / "checkpoints" / e["file"])
        filler.unlink()
        out, _ = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["write_failures"]["checkpoint"] >= 3, summary
    assert summary["final_checkpoint_written"] and summary["env_steps"] > full_at
    final = load_checkpoint(run_dir)
    assert final.payload["counters"]["env_steps"] == summary["env_steps"]
    assert not list((run_dir / "checkpoints").glob(".*.tmp"))  # no half-written files left
    for name in ("metrics.csv", "episodes.csv"):  # whole rows only, in order, going on after
        steps = [int(r.split(",")[1]) for r in (run_dir / name).read_text().splitlines()[1:]]
        assert steps == sorted(steps) and steps[-1] > full_at, name
    assert "Traceback" not in (run_dir / "logs" / "learner.log").read_text()


@pytest.mark.slow
def test_a_disk_that_stays_full_stops_the_run_cleanly(small_disk):
    run_dir = small_disk / "run"
    proc = launch_on(run_dir, "--time-limit", "120", "--checkpoint-retries", "3")
    try:
        wait_for(lambda: len(checkpoint_entries(run_dir)) >= 1, 60, "a checkpoint")
        fill(small_disk)
        good = checkpoint_entries(run_dir)[-1]
        out, _ = proc.communicate(timeout=60)  # stops within ~3 intervals, workers too
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, out
    assert "is full" in out and f"launch --resume {run_dir}" in out, out
    assert "Traceback" not in out
    newest = load_checkpoint(run_dir)
    assert newest.path.name in (good["file"], *[e["file"] for e in checkpoint_entries(run_dir)])


def test_a_row_file_never_holds_a_broken_row_and_loses_none(tmp_path, monkeypatch):
    import a3c.runs.metrics as M

    f = M.RowFile(tmp_path / "rows.csv", ("a", "b"))
    f.add([1, 2])
    f.flush()
    real_write = M.os.write

    def cut_short(fd, data):  # the disk takes half the bytes, then is full
        return real_write(fd, data[: len(data) // 2])

    monkeypatch.setattr(M.os, "write", cut_short)
    f.add([3, 4])
    f.add([5, 6])
    with pytest.raises(OSError):
        f.flush()
    assert (tmp_path / "rows.csv").read_bytes() == b"a,b\r\n1,2\r\n"  # undone, not garbled
    monkeypatch.setattr(M.os, "write", real_write)
    f.add([7, 8])
    f.close()
    assert (tmp_path / "rows.csv").read_bytes() == b"a,b\r\n1,2\r\n3,4\r\n5,6\r\n7,8\r\n"
