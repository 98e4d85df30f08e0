"""--learner-shards: the parameter vector split over learner processes, over real sockets."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
import zmq

from a3c.runs.checkpoint import latest_checkpoint
from a3c.wire.protocol import ERROR, GRADIENTS, HELLO, WELCOME, Message, Stats, decode
from a3c.wire.transport import connect_dealer, recv, routing_id, send
from tests.helpers import ROOT, cli, free_port, launch_and_kill, status_of, wait_for

PY = [sys.executable, "-m", "a3c.app.cli"]


def test_launch_with_two_learner_shards_solves_cartpole_and_checkpoints_the_whole_vector(
        tmp_path):
    run = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--learner-shards", "2", "--seed", "1", "--plain",
               "--run-dir", str(run), timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((run / "summary.json").read_text())
    assert summary["solved"] and summary["eval_return_mean"] >= summary["target_return"]
    head, shard = summary["learner_shards"]
    assert head["lo"] == 0 and head["hi"] == shard["lo"] and shard["hi"] > shard["lo"]
    # every gradient reached both slices: the shard applied about as many as the head
    assert 0.9 * summary["applied"] <= shard["applied"] <= 1.1 * summary["applied"]
    assert shard["rejected"] == {} and not shard["lost"]
    ckpt = torch.load(latest_checkpoint(run / "checkpoints"), weights_only=True)
    numel = sum(v.numel() for v in ckpt["model"].values())
    square_avg = ckpt["optimizer"]["square_avg"]
    assert square_avg.numel() == numel == shard["hi"]
    # both slices' optimizer statistics were gathered, not just the head's
    assert square_avg[:head["hi"]].abs().sum() > 0 and square_avg[shard["lo"]:].abs().sum() > 0
    assert "shard 1 joined" in (run / "logs" / "learner.log").read_text()


def test_a_shard_rejects_and_counts_a_bad_gradient(tmp_path):
    """A gradient slice of the wrong size gets an error reply and a counter; the run goes
    on, and the head's summary shows the shard's count."""
    run = tmp_path / "run"
    addr = f"tcp://127.0.0.1:{free_port()}"
    learner = subprocess.Popen([*PY, "learner", "--bind", addr, "--run-dir", str(run),
                                "--learner-shards", "2", "--target-return", "none",
                                "--total-steps", "10000000", "--time-limit", "60",
                                "--eval-episodes", "0"],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               cwd=ROOT)
    shard = subprocess.Popen([*PY, "shard", "--connect", addr, "--index", "1"],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             cwd=ROOT)
    ctx = zmq.Context()
    try:
        wait_for(lambda: status_of(run).get("run_id"), 60, "the learner")
        head = connect_dealer(ctx, addr, routing_id("probe"), max_bytes=1 << 26)
        welcome = None
        for _ in range(100):  # 'busy' until the shard joined
            send(head, Message(HELLO, body={"host": "probe", "pid": 1, "signature": ""}))
            assert head.poll(10_000)
            welcome = decode(recv(head))
            if welcome.kind == WELCOME:
                break
            time.sleep(0.1)
        assert welcome is not None and welcome.kind == WELCOME
        (endpoint, lo, hi), = welcome.body["shards"]
        probe = connect_dealer(ctx, endpoint, routing_id("probe"), max_bytes=1 << 26)
        send(probe, Message(HELLO, run_id=welcome.run_id, body={"signature": ""}))
        assert probe.poll(10_000)
        assert decode(recv(probe)).kind == WELCOME
        body = Stats(steps=5, episodes=[], sps=0.0, wait_s=0.0, losses={}).to_body()
        send(probe, Message(GRADIENTS, run_id=welcome.run_id, body=body,
                            tensors={"grad": np.zeros(hi - lo + 1, np.float32)}))
        assert probe.poll(10_000)
        reply = decode(recv(probe))
        assert reply.kind == ERROR and reply.body["reason"] == "shape", reply.body
        send(probe, Message(GRADIENTS, run_id="another-run", body=body,
                            tensors={"grad": np.zeros(hi - lo, np.float32)}))
        assert probe.poll(10_000)
        assert decode(recv(probe)).body["reason"] == "run_id"
        # a good slice is applied and answered with the shard's parameters
        send(probe, Message(GRADIENTS, run_id=welcome.run_id, body=body,
                            tensors={"grad": np.ones(hi - lo, np.float32)}))
        assert probe.poll(10_000)
        good = decode(recv(probe))
        assert good.kind == "params" and good.version == 1
        assert good.tensors["params"].shape == (hi - lo,)
        probe.close(0)
        head.close(0)
        wait_for(lambda: status_of(run).get("wall_s", 0) > 1.0, 30, "a status")
        learner.send_signal(signal.SIGTERM)
        out, _ = learner.communicate(timeout=60)
        shard_out, _ = shard.communicate(timeout=30)
    finally:
        ctx.term()
        for p in (learner, shard):
            if p.poll() is None:
                p.kill()
    assert learner.returncode == 130, out
    assert shard.returncode == 0, shard_out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["learner_shards"][1]["rejected"] == {"shape": 1, "run_id": 1}, summary
    assert summary["learner_shards"][1]["applied"] == 1


@pytest.mark.slow
def test_a_killed_shard_stops_the_run_and_a_resume_with_shards_finishes_it(tmp_path):
    run = tmp_path / "run"
    args = ["--workers", "2", "--learner-shards", "2", "--plain", "--seed", "3",
            "--target-return", "none", "--total-steps", "600000", "--checkpoint-every", "0.3",
            "--eval-episodes", "4"]
    code, out = launch_and_kill(run, args, "shard-1.log")
    assert code == 1, out
    lost = json.loads((run / "summary.json").read_text())
    assert lost["stop_reason"] == "shard_lost" and not lost["final_checkpoint_written"], lost
    assert "learner shard 1" in lost["error"]
    newest = latest_checkpoint(run / "checkpoints")
    assert newest is not None
    saved = torch.load(newest, weights_only=True)
    assert lost["env_steps"] < 600_000

    resumed = cli("launch", "--resume", str(run), "--plain", "--workers", "2", timeout=300)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    summary = json.loads((run / "summary.json").read_text())
    assert summary["stop_reason"] == "total_steps", summary
    assert summary["resumed_from"] == str(newest)
    assert summary["env_steps"] >= 600_000 and summary["updates"] > saved["counters"]["updates"]
    assert len(summary["learner_shards"]) == 2 and summary["learner_shards"][1]["applied"] > 0
    # the shard was handed its slice's saved version and optimizer state, not a fresh one
    log = (run / "logs" / "shard-1.log").read_text()
    assert f"at version {saved['shards'][1]['version']}" in log, log
