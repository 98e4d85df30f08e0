"""``launch --backend ray`` on a real local Ray cluster of two nodes (``ray start --head`` and a
second ``ray start --address``, each with its own raylet): the learner and the workers are Ray
actors placed across both nodes, the training traffic is ZeroMQ with CURVE, and the run solves
CartPole. A worker actor killed mid-run is restarted by Ray and rejoins; a killed learner actor
is one line, and the run resumes."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from tests.helpers import ROOT, free_port, wait_for

pytestmark = pytest.mark.slow

ray = pytest.importorskip("ray", reason="the ray extra is not installed (pip install -e '.[ray]')")

RAY = str(Path(sys.executable).with_name("ray"))


def ray_cli(*args: str, env: dict, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([RAY, *args], env=env, capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    if shutil.which(RAY) is None:
        pytest.skip(f"no ray command beside {sys.executable}")
    temp = tmp_path_factory.mktemp("ray")
    port = free_port()
    # token authentication with a token of its own: a ~/.ray/auth_token left by another Ray
    # on this machine would otherwise be read by some processes and not by others
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_TMPDIR": str(temp),
           "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": uuid.uuid4().hex + uuid.uuid4().hex}
    common = ["--num-cpus", "2", "--disable-usage-stats", "--include-log-monitor=false"]
    head = ray_cli("start", "--head", f"--port={port}", "--include-dashboard=false",
                   f"--temp-dir={temp}", *common, env=env)
    assert head.returncode == 0, head.stdout + head.stderr
    address = f"127.0.0.1:{port}"
    try:
        second = ray_cli("start", f"--address={address}", *common, env=env)
        assert second.returncode == 0, second.stdout + second.stderr
        deadline = time.monotonic() + 60
        while True:
            probe = subprocess.run(
                [sys.executable, "-c", "import ray; ray.init(address='" + address + "', "
                 "logging_level='ERROR'); print(len([n for n in ray.nodes() if n['Alive']]))"],
                env=env, capture_output=True, text=True, timeout=120)
            if probe.stdout.strip().endswith("2"):
                break
            assert time.monotonic() < deadline, probe.stdout + probe.stderr
            time.sleep(1)
        yield address, env
    finally:
        ray_cli("stop", "--force", env=env)


def ray_launch(address: str, run_dir: Path, *args: str) -> list[str]:
    """``launch --backend ray`` on the cluster: two CartPole workers, then ``args``."""
    return [sys.executable, "-m", "a3c.app.cli", "launch", "--backend", "ray", "--ray-address",
            address, "--workers", "2", "--env", "CartPole-v1", "--run-dir", str(run_dir), *args]


def kill_actor(proc: subprocess.Popen, actor: str, count: int, ready: Callable[[], Any],
               what: str, timeout: float) -> tuple[str, str]:
    """Once ``ready()`` (within 180 s, the launch still running), SIGKILL the process of the
    first of the ``count`` actors of class ``actor`` (the Ray worker running it, not its
    child); the launch's output once it ends within ``timeout`` s."""
    try:
        wait_for(lambda: ready() or proc.poll() is not None, 180, what)
        assert proc.poll() is None, proc.communicate()
        found = subprocess.run(["pgrep", "-f", f"ray::{actor}"], capture_output=True,
                               text=True).stdout.split()
        assert len(found) == count, found
        os.kill(int(found[0]), 9)
        return proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_launch_on_a_two_node_ray_cluster_solves_cartpole(ray_cluster, tmp_path):
    address, env = ray_cluster
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        ray_launch(address, run_dir, "--target-return", "475", "--seed", "1",
                   "--total-steps", "3000000"),
        env=env, capture_output=True, text=True, timeout=400, cwd=ROOT)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "launch: ray: 2 node(s) in use" in out, out  # SPREAD put actors on both nodes
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["solved"] and summary["rejected"] == {}, summary
    log = (run_dir / "logs" / "learner.log").read_text()
    # both workers joined over the wire, with the run's CURVE keys (the learner bound 0.0.0.0)
    assert len(set(re.findall(r"worker (ray-worker-\d) joined", log))) == 2, log
    assert "without authentication" not in log


def test_launch_on_ray_with_two_learner_shards_solves_cartpole(ray_cluster, tmp_path):
    """The learner's shard is an actor of its own (the four CPUs: learner, shard, two
    workers), bound to every interface of its node with the learner's keys."""
    address, env = ray_cluster
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        ray_launch(address, run_dir, "--learner-shards", "2", "--target-return", "475",
                   "--seed", "2", "--total-steps", "3000000"),
        env=env, capture_output=True, text=True, timeout=400, cwd=ROOT)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "launch: ray: learner shards on 1:" in out, out
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["solved"] and summary["rejected"] == {}, summary
    shard = summary["learner_shards"][1]
    assert shard["applied"] > 0 and shard["rejected"] == {}, shard
    log = (run_dir / "logs" / "learner.log").read_text()
    assert "shard 1 joined" in log and "without authentication" not in log, log


def test_a_study_runs_its_trials_on_the_ray_cluster(ray_cluster, tmp_path):
    """a3c tune --backend ray: each trial's run a launch whose learner and workers are actors
    on the cluster; its evaluations reach the pruner and its final one is the trial's value."""
    optuna = pytest.importorskip("optuna", reason="the tune extra is not installed")
    address, env = ray_cluster
    study = tmp_path / "study"
    proc = subprocess.run(
        [sys.executable, "-m", "a3c.app.cli", "tune", "--backend", "ray", "--ray-address",
         address, "--env", "CartPole-v1", "--algo", "a3c", "--trials", "2", "--total-steps",
         "20000", "--eval-every", "5000", "--eval-episodes", "3", "--study-name", "s",
         "--study-dir", str(study), "--plain"],
        env=env, capture_output=True, text=True, timeout=400, cwd=ROOT)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    trials = optuna.load_study(study_name="s", storage=f"sqlite:///{study / 'study.db'}"
                               ).get_trials(deepcopy=False)
    assert len(trials) == 2 and all(t.state.name in ("COMPLETE", "PRUNED") for t in trials)
    for t in trials:
        folder = study / f"trial-{t.number:04d}"
        log = (folder / "seed-1.log").read_text()
        assert "launch: ray: learner on" in log and "launch: ray: workers on" in log, log
        assert t.intermediate_values, t  # the periodic evaluations were reported
        if t.state.name == "COMPLETE":
            summary = json.loads((folder / "seed-1" / "summary.json").read_text())
            assert t.value == summary["eval_return_mean"]


def test_a_missing_cluster_is_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "a3c.app.cli", "launch", "--backend", "ray", "--ray-address",
         f"127.0.0.1:{free_port()}", "--workers", "1", "--run-dir", str(tmp_path / "r")],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
        env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and "--ray-address" in proc.stderr, proc.stderr


def test_a_killed_worker_actor_is_restarted_by_ray_and_rejoins(ray_cluster, tmp_path):
    address, env = ray_cluster
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        ray_launch(address, run_dir, "--target-return", "none", "--seed", "2",
                   "--total-steps", "1500000"),
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    log = run_dir / "logs" / "learner.log"
    # both joined, so the process killed is a worker that was training
    out, _ = kill_actor(proc, "WorkerActor", 2, lambda: all(
        f"ray-worker-{i} joined" in (log.read_text() if log.exists() else "") for i in (0, 1)),
        "both workers to join", timeout=300)
    assert proc.returncode == 0, out
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "total_steps" and summary["env_steps"] >= 1_500_000
    text = log.read_text()
    # one of the two names joined a second time: the restarted actor's new process
    joins = re.findall(r"worker (ray-worker-\d) (?:joined|rejoined)", text)
    assert len(joins) >= 3 and len(set(joins)) == 2, text


def test_a_killed_learner_actor_is_one_line_and_the_run_resumes(ray_cluster, tmp_path):
    """The learner's actor killed mid-run (its process, as a lost node would): launch ends
    with one line naming it and exit 1, no traceback; the learner it ran had checkpointed,
    and the same command with --resume continues the run to its step budget."""
    address, env = ray_cluster
    run_dir = tmp_path / "run"
    args = ("--target-return", "none", "--seed", "3", "--total-steps", "400000",
            "--checkpoint-every", "1")
    proc = subprocess.Popen(ray_launch(address, run_dir, *args), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    ckpts = run_dir / "checkpoints"
    out, err = kill_actor(proc, "LearnerActor", 1,
                          lambda: ckpts.is_dir() and any(ckpts.glob("ckpt-*.pt")),
                          "the first checkpoint", timeout=120)
    assert proc.returncode == 1, out + err
    assert "Traceback" not in err and "the learner's actor died" in err, err
    assert f"--resume {run_dir}" in err
    again = subprocess.run(ray_launch(address, run_dir, *args, "--resume", str(run_dir)),
                           env=env, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert again.returncode == 0, again.stdout + again.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "total_steps" and summary["env_steps"] >= 400_000
    assert "resumed from" in (run_dir / "logs" / "learner.log").read_text()
