"""Shared test helpers, for every tier: a tiny env with episode ends where a test wants them,
free ports, running the CLI as real processes, a learner served in a thread with a hand-made
worker, and readers of the README and of a run folder."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
import zmq

from a3c.config.settings import train_config
from a3c.nn.models import build_model, signature_extra
from a3c.nn.params import model_signature
from a3c.runs.folder import RunDir
from a3c.wire import protocol as P
from a3c.wire.protocol import Message, decode, encode
from a3c.wire.transport import bind_router
from envs import env_info
from learner.run import LearnerRun
from learner.server import make_server
from learner.stoprules import StopRules

ROOT = Path(__file__).resolve().parents[1]


class CountEnv(gym.Env):
    """Observation: the step index in the episode plus 0.5 (never an all-zero input).
    Terminates after ``length`` steps; reward 1 per step."""

    def __init__(self, length: int = 3):
        self.length = length
        self.observation_space = gym.spaces.Box(0, 1000, (1,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.5], np.float32), {}

    def step(self, action):
        self.t += 1
        return np.array([self.t + 0.5], np.float32), 1.0, self.t >= self.length, False, {}


def wait_for(pred: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll ``pred`` until it is truthy (its value) or fail the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli(*args: str, timeout: float = 240, check: bool = False,
        env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m a3c.app.cli ARGS`` (or ``launch`` when args[0] == 'launch')."""
    full_env = {**os.environ, **(env or {})}
    proc = subprocess.run([sys.executable, "-m", "a3c.app.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=full_env, cwd=ROOT)
    if check and proc.returncode != 0:
        raise AssertionError(f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}")
    return proc


def config(**flat):
    """A validated TrainConfig from flat setting names (as flags and presets name them)."""
    return train_config(flat)


DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
RUNS_MARK = "<!-- test: runs -->"


def doc_blocks() -> list[tuple[Path, str, str, bool]]:
    """Every fenced block of the README and the manual: (file, language, text, whether it is
    marked ``<!-- test: runs -->`` on the line before it)."""
    out = []
    for path in DOC_FILES:
        text = path.read_text()
        for m in re.finditer(r"(^[^\n]*\n)?```(\w+)\n(.*?)```", text, re.S | re.M):
            marked = (m.group(1) or "").strip() == RUNS_MARK
            out.append((path, m.group(2), m.group(3), marked))
    return out


def readme_files() -> dict[str, str]:
    """The ```python blocks of the README and the manual that start with ``# NAME.py``: files
    a reader saves."""
    files = {}
    for _, lang, block, _ in doc_blocks():
        m = re.match(r"# (\w+\.py)\b", block.splitlines()[0]) if lang == "python" else None
        if m:
            files[m.group(1)] = block
    return files


def status_of(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "status.json").read_text())
    except (OSError, ValueError):
        return {}


def checkpoint_entries(run_dir: Path) -> list[dict]:
    try:
        return json.loads((run_dir / "checkpoints" / "index.json").read_text())["checkpoints"]
    except (OSError, ValueError, KeyError):
        return []


def serving(tmp_path, port, rule_class, **flat):
    """A learner serving one CartPole run with ``rule_class`` in a thread, stopped after."""
    torch.manual_seed(0)
    cfg = config(env="CartPole-v1", hidden=[16], envs_per_worker=2, t_max=4,
                 target_return=None, heartbeat_timeout=30.0, **flat)
    info = env_info(cfg.env)
    model = build_model(cfg, info.observation_space, info.action_space)
    sig = model_signature(model, signature_extra(cfg, info.observation_space, info.action_space))
    rule = rule_class(model, cfg, info)
    folder = RunDir(tmp_path / "run")
    folder.create("")
    run = LearnerRun(folder, cfg, rule, sig, StopRules(cfg.stop, None))
    run.run_id = "run-1"
    ctx = zmq.Context()
    sock, endpoint = bind_router(ctx, f"tcp://127.0.0.1:{port}", max_bytes=1 << 20)
    srv = make_server(run, sock, endpoint, max_bytes=1 << 20, log=lambda text: None)
    thread = threading.Thread(target=srv.serve, daemon=True)
    thread.start()
    yield srv
    srv.stop.request("test")
    thread.join(5)
    srv.monitor.close()
    sock.close(0)
    ctx.term()


class FakeWorker:
    """A DEALER speaking the protocol by hand."""

    def __init__(self, endpoint: str, name: str = "w-test"):
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.IDENTITY, name.encode())
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(endpoint)
        self.name = name
        self.seq = 0

    def send_frames(self, frames):
        self.sock.send_multipart(frames)

    def send(self, msg: Message) -> None:
        self.seq += 1
        msg.seq, msg.worker_id = self.seq, self.name
        self.send_frames(encode(msg))

    def recv(self, timeout: float = 5.0) -> Message:
        assert self.sock.poll(int(timeout * 1000)), "no reply"
        return decode(self.sock.recv_multipart())

    def hello(self, signature: str = "") -> Message:
        self.send(Message(P.HELLO, body={"host": "h", "pid": 1, "signature": signature}))
        return self.recv()

    def close(self):
        self.sock.close(0)
        self.ctx.term()


def grad_msg(**kw) -> Message:
    defaults = dict(kind=P.GRADIENTS, run_id="run-1", version=0,
                    tensors={"grad": np.zeros(4, np.float32)})
    return Message(**{**defaults, **kw})


def need(module: str) -> None:
    """Skip the test when an optional family's package is not installed."""
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} is not installed (pip install -e '.[all]' installs every family)")


def first_solved(seeds: Sequence[int], run: Callable[[int], dict]) -> list[dict]:
    """The summaries of ``run(seed)`` for each seed in turn, up to the first solved run: an
    asynchronous run does not repeat per seed, so a learning test of one may try a few."""
    tries = []
    for seed in seeds:
        tries.append(run(seed))
        if tries[-1]["solved"]:
            break
    return tries


def load_rule_class(algo: str) -> Any:
    """The learner half ``algo``'s record names."""
    from a3c.config.algorithms import algorithm, load

    return load(algorithm(algo).rule)


def pid_writing(log: Path, timeout: float = 30) -> int:
    """The pid of the process whose standard output is ``log`` (a fork of launch's zygote is
    found so: its command line is the zygote's)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for pid in os.listdir("/proc"):
            if pid.isdigit():
                try:
                    if os.readlink(f"/proc/{pid}/fd/1") == str(log):
                        return int(pid)
                except OSError:
                    continue
        time.sleep(0.1)
    raise AssertionError(f"no process writes {log}")


def launch_and_kill(run: Path, args: list[str], log: str) -> tuple[int, str]:
    """``launch ARGS --run-dir RUN``; once it has written two checkpoints, SIGKILL the child
    writing logs/LOG; the launch's exit code and output."""
    launch = subprocess.Popen([sys.executable, "-m", "a3c.app.cli", "launch", *args,
                               "--run-dir", str(run)], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        wait_for(lambda: len(checkpoint_entries(run)) >= 2, 120, "two checkpoints")
        os.kill(pid_writing(run / "logs" / log), 9)
        out, _ = launch.communicate(timeout=120)
    finally:
        if launch.poll() is None:
            launch.kill()
    return launch.returncode, out
