"""A live learner under fuzz while a real worker trains: thousands of malformed messages of
every kind (generated with hypothesis, plus raw random frames) and a flood of large ones.
The learner must never crash, never let a bad message move its parameters, count every
rejection by reason, and keep its memory bounded."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from a3c.wire import protocol as P
from a3c.wire.protocol import Message, decode, encode
from tests.helpers import ROOT, free_port

pytestmark = pytest.mark.slow

SENT: Counter[str] = Counter()  # messages sent, by the reason they must be rejected for
FUZZ = settings(max_examples=200, deadline=None, database=None,
                suppress_health_check=list(HealthCheck))


class Live:
    """A learner (1 MiB message limit) and one real worker, by hand, for the module."""

    def __init__(self, tmp: Path):
        self.run_dir = tmp / "run"
        self.addr = f"tcp://127.0.0.1:{free_port()}"
        py = [sys.executable, "-m", "a3c.app.cli"]
        self.learner = subprocess.Popen(
            [*py, "learner", "--bind", self.addr, "--run-dir", str(self.run_dir),
             "--max-message-mb", "1", "--target-return", "none", "--total-steps", "100000000",
             "--time-limit", "300", "--lr", "1e-3"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
        self.worker = subprocess.Popen([*py, "worker", "--connect", self.addr],
                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                       text=True, cwd=ROOT)
        self.ctx = zmq.Context()
        self.sock = self.connect(b"fuzzer")
        deadline = time.monotonic() + 60
        while self.status().get("updates", 0) < 20:
            assert time.monotonic() < deadline, "the real worker never trained"
            time.sleep(0.1)
        self.sock.send_multipart(encode(Message(P.HELLO, body={"host": "f", "pid": 1,
                                                               "signature": ""})))
        welcome = self.recv()
        self.run_id = welcome.run_id
        self.numel = welcome.tensors["params"].size
        self.signature = welcome.body["signature"]

    def connect(self, identity: bytes) -> zmq.Socket:
        sock = self.ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.IDENTITY, identity)
        sock.setsockopt(zmq.LINGER, 0)
        sock.connect(self.addr)
        return sock

    def status(self) -> dict:
        try:
            return json.loads((self.run_dir / "status.json").read_text())
        except (OSError, ValueError):
            return {}

    def recv(self, timeout: float = 10.0) -> Message:
        assert self.sock.poll(int(timeout * 1000)), "the learner did not answer"
        return decode(self.sock.recv_multipart())

    def exchange(self, frames: list, want: str | None) -> None:
        """Send malformed ``frames``; the reply must be an error with reason ``want``."""
        self.sock.send_multipart(frames)
        reply = self.recv()
        assert reply.kind == P.ERROR, reply
        if want is not None:
            assert reply.body["reason"] == want, (want, reply.body)
        SENT[reply.body["reason"]] += 1

    def close(self) -> None:
        self.sock.close(0)
        self.ctx.term()
        for p in (self.learner, self.worker):
            if p.poll() is None:
                p.kill()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    env = Live(tmp_path_factory.mktemp("fuzz"))
    yield env
    env.close()


def header(live: Live, **changes) -> dict:
    h = {"p": P.PROTOCOL_VERSION, "k": P.GRADIENTS, "r": live.run_id, "w": "fuzzer", "s": 1,
         "v": 0, "b": {}, "t": [["grad", "float32", [live.numel]]]}
    h.update(changes)
    return h


def frames(h: dict, *buffers: bytes) -> list[bytes]:
    return [msgpack.packb(h, use_bin_type=True), *buffers]


def grad_bytes(live: Live) -> bytes:
    return np.zeros(live.numel, np.float32).tobytes()


@settings(FUZZ, max_examples=800)
@given(st.lists(st.binary(min_size=1, max_size=300), min_size=1, max_size=5))
def test_random_frames(live, raw):
    live.exchange(raw, None)


@FUZZ
@given(st.binary(max_size=50))
def test_invalid_msgpack(live, tail):
    live.exchange([b"\xc1" + tail], "msgpack")


@FUZZ
@given(st.integers(0, 6).filter(lambda k: k != 1))
def test_wrong_frame_count(live, k):
    live.exchange(frames(header(live), *([grad_bytes(live)] * k)), "frames")


@FUZZ
@given(st.text(max_size=20).filter(lambda k: k not in P.KINDS))
def test_unknown_kind(live, kind):
    live.exchange(frames(header(live, k=kind), grad_bytes(live)), "kind")


@FUZZ
@given(st.integers(-10**6, 10**6).filter(lambda v: v != P.PROTOCOL_VERSION))
def test_wrong_protocol_version(live, version):
    live.exchange(frames(header(live, p=version), grad_bytes(live)), "version")


@FUZZ
@given(st.text(min_size=1, max_size=20))
def test_wrong_run_id(live, run_id):
    if run_id == live.run_id:
        run_id += "x"
    live.exchange(frames(header(live, r=run_id), grad_bytes(live)), "run_id")


@FUZZ
@given(st.binary(min_size=1, max_size=16))
def test_unknown_worker(live, name):
    sock = live.sock
    live.sock = live.connect(b"stranger-" + name)
    try:
        live.exchange(frames(header(live, r=""), grad_bytes(live)), "unknown_worker")
    finally:
        live.sock.close(0)
        live.sock = sock


@FUZZ
@given(st.text(alphabet="0123456789abcdef", min_size=1, max_size=16))
def test_wrong_model_signature(live, sig):
    if sig == live.signature:
        sig = sig[:-1] + ("0" if sig[-1] != "0" else "1")
    h = header(live, k=P.HELLO, b={"host": "f", "pid": 1, "signature": sig}, t=[])
    live.exchange(frames(h), "signature")


@FUZZ
@given(st.sampled_from(["complex64", "complex128", "object", "<f4", "U8", "float128", "str",
                        "int16", "uint64", "void", ""]))
def test_dtype_outside_allowlist(live, dtype):
    live.exchange(frames(header(live, t=[["grad", dtype, [live.numel]]]), grad_bytes(live)),
                  "dtype")


@FUZZ
@given(st.integers(-200, 200).filter(lambda d: d != 0), st.sampled_from(["float32", "float16",
                                                                         "uint8"]))
def test_shape_mismatch(live, delta, dtype):
    n = max(1, live.numel + delta)
    if n == live.numel:
        n += 1
    buf = np.zeros(n, dtype).tobytes()
    live.exchange(frames(header(live, t=[["grad", dtype, [n]]]), buf), "shape")


@FUZZ
@given(st.integers(-64, 64).filter(lambda d: d != 0))
def test_byte_size_mismatch(live, delta):
    buf = b"\x00" * max(0, live.numel * 4 + delta)
    if len(buf) == live.numel * 4:
        buf += b"\x00"
    live.exchange(frames(header(live), buf), "size")


@FUZZ
@given(st.lists(st.integers(0, 10**9), min_size=1, max_size=8),
       st.sampled_from([np.nan, np.inf, -np.inf]))
def test_nan_and_inf(live, positions, bad):
    g = np.zeros(live.numel, np.float32)
    g[[p % live.numel for p in positions]] = bad
    live.exchange(frames(header(live), g.tobytes()), "nonfinite")


@FUZZ
@given(st.integers(2, 4))
def test_over_the_size_limit(live, parts):
    size = (1 << 20) // parts + 1024  # each frame under the socket limit, the total over
    buf = b"\x00" * size
    h = header(live, t=[[f"x{i}", "uint8", [size]] for i in range(parts)])
    live.exchange(frames(h, *([buf] * parts)), "too_large")


@FUZZ
@given(st.sampled_from([{"steps": -1}, {"steps": "many"}, {"sps": -3.0}, {"episodes": 5},
                        {"episodes": [[1.0]]}, {"episodes": [["a", 3]]},
                        {"losses": {"x": "y"}}, {"wait_s": -1}]))
def test_bad_body(live, body):
    live.exchange(frames(header(live, b=body), grad_bytes(live)), "body")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_flood_keeps_memory_bounded(live):
    """3,000 messages of 0.9 MB (2.7 GB offered) as fast as the socket takes them."""
    before = rss_mb(live.learner.pid)
    size = 900_000 // 4
    buf = np.zeros(size, np.float32).tobytes()
    flood = frames(header(live, t=[["grad", "float32", [size]]]), buf)
    sent, peak = 0, before
    sock = live.connect(b"flooder")
    sock.setsockopt(zmq.RCVHWM, 1)
    try:
        while sent < 3000:
            try:
                sock.send_multipart(flood, flags=zmq.NOBLOCK, copy=False)
                sent += 1
            except zmq.Again:
                time.sleep(0.001)
            if sent % 200 == 0:
                peak = max(peak, rss_mb(live.learner.pid))
        deadline = time.monotonic() + 60
        # all of it, before the flooder hangs up (what is in flight when it does is dropped)
        while live.status().get("rejected", {}).get("shape", 0) < SENT["shape"] + 3000 - 16:
            assert time.monotonic() < deadline, "flood not processed"
            time.sleep(0.1)
            peak = max(peak, rss_mb(live.learner.pid))
    finally:
        sock.close(0)
    assert live.learner.poll() is None
    print(f"\nflood: learner RSS {before:.0f} MB before, peak {peak:.0f} MB")
    assert peak - before < 200


def test_learner_survived_counted_everything_and_kept_its_model(live):
    time.sleep(1.0)  # let the status file catch up
    assert live.learner.poll() is None and live.worker.poll() is None
    # an oversized single frame is dropped by the socket itself (ZMQ_MAXMSGSIZE): no reply
    sock = live.connect(b"oversize")
    sock.send_multipart([b"\x00" * (2 << 20)])
    assert not sock.poll(1000)
    sock.close(0)
    flood = 3000
    deadline = time.monotonic() + 30  # a loaded machine may still be working through the flood
    while True:
        status = live.status()
        rejected = Counter(status["rejected"])
        rejected.pop("unroutable", None)
        if rejected["shape"] >= SENT["shape"] + flood - 16 or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert rejected["shape"] >= SENT["shape"] + flood - 16  # a few may still be queued
    rejected["shape"] = SENT["shape"]
    assert rejected == SENT, (rejected, SENT)
    total = sum(SENT.values())
    print(f"\nfuzz: {total} malformed messages rejected by reason {dict(SENT)}, "
          f"plus a flood of {flood}")
    assert total > 1000
    # only the real worker's gradients were ever applied
    by_name = {w["name"]: w for w in status["workers"]}
    assert by_name["fuzzer"]["updates"] == 0
    assert "flooder" not in by_name  # its connection closed: forgotten at once
    real = [w for n, w in by_name.items() if n not in ("fuzzer", "flooder")]
    assert len(real) == 1 and real[0]["updates"] == status["updates"] == status["version"]
    live.learner.send_signal(signal.SIGTERM)
    out, _ = live.learner.communicate(timeout=60)
    assert live.learner.returncode == 130 and "Traceback" not in out
    import torch

    from a3c.runs.checkpoint import load_checkpoint

    ckpt = load_checkpoint(live.run_dir).payload
    assert all(bool(torch.isfinite(t).all()) for t in ckpt["model"].values())
    assert ckpt["version"] == ckpt["counters"]["updates"]
