"""CURVE: allowlisted workers train; keyless, wrong-key and unlisted clients get nothing."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
import zmq
import zmq.auth

from a3c.wire import protocol as P
from a3c.wire.protocol import Message, encode
from tests.helpers import ROOT, cli, free_port

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    folder = tmp_path_factory.mktemp("keys")
    cli("keys", "generate", str(folder), "--workers", "2", check=True)
    return folder


def test_generate_makes_pairs_and_an_allowlist(keys):
    assert (keys / "learner.key").is_file() and (keys / "learner.key_secret").is_file()
    assert sorted(p.name for p in (keys / "allowed").iterdir()) == ["worker-0.key",
                                                                      "worker-1.key"]
    assert (keys / "workers" / "worker-0.key_secret").stat().st_mode & 0o077 == 0


def test_allowlisted_workers_train_over_curve(keys, tmp_path):
    run_dir = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--plain", "--keys", str(keys), "--run-dir",
               str(run_dir), "--bind", f"tcp://127.0.0.1:{free_port()}", "--target-return",
               "195", "--total-steps", "1500000", timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert json.loads((run_dir / "summary.json").read_text())["solved"]


@pytest.fixture(scope="module")
def curve_learner(keys, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("curve") / "run"
    addr = f"tcp://127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "a3c.app.cli", "learner", "--keys", str(keys),
                             "--bind", addr, "--run-dir", str(run_dir), "--time-limit", "120"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=ROOT)
    deadline = time.monotonic() + 30
    while not (run_dir / "status.json").exists():
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    yield addr, run_dir
    proc.kill()
    proc.wait()


def hello_gets_reply(addr: str, curve: tuple[bytes, bytes, bytes] | None) -> bool:
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    if curve is not None:
        sock.curve_publickey, sock.curve_secretkey, sock.curve_serverkey = curve
    sock.connect(addr)
    sock.send_multipart(encode(Message(P.HELLO, body={"host": "x", "pid": 1,
                                                      "signature": ""})))
    got = bool(sock.poll(2000))
    sock.close(0)
    ctx.term()
    return got


def seen(run_dir) -> tuple:
    """What the learner knows: worker names, rejections, updates (once status.json, rewritten
    twice a second, has caught up)."""
    time.sleep(0.6)
    status = json.loads((run_dir / "status.json").read_text())
    return ({w["name"] for w in status["workers"]}, status["rejected"], status["updates"])


def nothing_new(before: tuple, after: tuple) -> bool:
    """No worker joined (known ones may be forgotten meanwhile), no message rejected or
    applied (failed handshakes are counted apart: see handshakes())."""
    def messages(rejected: dict) -> dict:
        return {k: v for k, v in rejected.items() if k != "handshake"}

    return (after[0] <= before[0] and messages(after[1]) == messages(before[1])
            and after[2] == before[2])


def handshakes(state: tuple) -> int:
    return state[1].get("handshake", 0)


def test_listed_key_is_answered(curve_learner, keys):
    addr, _ = curve_learner
    pub, sec = zmq.auth.load_certificate(str(keys / "workers" / "worker-1.key_secret"))
    server, _ = zmq.auth.load_certificate(str(keys / "learner.key"))
    assert hello_gets_reply(addr, (pub, sec, server))


def test_clients_without_the_right_keys_get_nothing(curve_learner, keys, tmp_path):
    addr, run_dir = curve_learner
    server, _ = zmq.auth.load_certificate(str(keys / "learner.key"))
    listed_pub, listed_sec = zmq.auth.load_certificate(
        str(keys / "workers" / "worker-0.key_secret"))
    zmq.auth.create_certificates(str(tmp_path), "stranger")
    stranger_pub, stranger_sec = zmq.auth.load_certificate(str(tmp_path / "stranger.key_secret"))
    wrong_server, _ = zmq.auth.load_certificate(str(tmp_path / "stranger.key"))
    before = seen(run_dir)
    assert not hello_gets_reply(addr, None)  # no key at all
    assert not hello_gets_reply(addr, (stranger_pub, stranger_sec, server))  # not allowlisted
    assert not hello_gets_reply(addr, (listed_pub, listed_sec, wrong_server))  # wrong server key
    after = seen(run_dir)
    assert nothing_new(before, after)
    # each client that failed its handshake was counted (the keyless one, and the one with
    # a key not in the allowlist, at least once each; ZeroMQ retries them)
    assert handshakes(after) >= handshakes(before) + 2, after


def test_unlisted_worker_process_reports_the_failed_handshake(curve_learner, keys, tmp_path):
    addr, run_dir = curve_learner
    other = tmp_path / "other"
    cli("keys", "generate", str(other), "--workers", "1", check=True)
    # the learner's public key is right, but this worker's key is not in the allowlist
    (other / "learner.key").write_bytes((keys / "learner.key").read_bytes())
    before = seen(run_dir)
    proc = cli("worker", "--connect", addr, "--keys", str(other), "--give-up-after", "2",
               "--request-timeout", "0.5", "--max-backoff", "0.5", timeout=30)
    assert proc.returncode == 2 and "giving up" in proc.stderr
    assert "CURVE handshake with the learner failed" in proc.stderr
    assert nothing_new(before, seen(run_dir))


def test_non_loopback_bind_needs_keys_or_insecure(tmp_path):
    proc = cli("learner", "--bind", f"tcp://0.0.0.0:{free_port()}", "--run-dir",
               str(tmp_path / "r"))
    assert proc.returncode == 2 and "pass --keys DIR" in proc.stderr
    assert not (tmp_path / "r").exists()
    proc = cli("learner", "--bind", f"tcp://0.0.0.0:{free_port()}", "--insecure", "--run-dir",
               str(tmp_path / "r2"), "--time-limit", "0.3", "--eval-episodes", "0")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "WARNING" in proc.stdout and "without authentication" in proc.stdout
