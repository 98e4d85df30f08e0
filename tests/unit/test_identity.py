"""Worker identities cannot be taken over (issue: a new connection using a live worker's name
took over its traffic; under CURVE, worker-1's key with worker-0's name knocked worker-0 off),
hellos are paced, and a closed connection is forgotten at once."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import torch
import zmq

from a3c.nn.models import build_model, signature_extra
from a3c.nn.params import model_signature
from a3c.runs.folder import RunDir
from a3c.wire import protocol as P
from a3c.wire.keys import client_keys, generate, server_keys, start_authenticator
from a3c.wire.protocol import Message, Stats, decode
from a3c.wire.transport import bind_router, name_of, routing_id
from envs import env_info
from learner.a3c import A3CRule
from learner.connections import HELLO_BURST
from learner.run import LearnerRun
from learner.server import make_server
from learner.stoprules import StopRules
from tests.helpers import FakeWorker, config


class Peer(FakeWorker):
    """A hand-made worker with a chosen routing id and, optionally, CURVE keys."""

    def __init__(self, endpoint: str, routing: bytes, curve=None):
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.IDENTITY, routing)
        self.sock.setsockopt(zmq.LINGER, 0)
        if curve is not None:
            self.sock.curve_publickey, self.sock.curve_secretkey = curve.public, curve.secret
            self.sock.curve_serverkey = curve.server_public
        self.sock.connect(endpoint)
        self.name = name_of(routing)
        self.seq = 0

    def answered(self, timeout: float = 1.0) -> Message | None:
        if not self.sock.poll(int(timeout * 1000)):
            return None
        return decode(self.sock.recv_multipart())

    def gradient(self, srv) -> Message | None:
        self.send(Message(P.GRADIENTS, run_id="run-1", tensors={
            "grad": np.zeros(srv.rule.numel, np.float32)}, body=Stats(steps=1).to_body()))
        return self.answered(5.0)


def test_routing_ids_are_the_name_and_a_token_nobody_can_guess():
    a, b = routing_id("host-1-0"), routing_id("host-1-0")
    assert a != b and len(a) == len(b"host-1-0~") + 16
    assert name_of(a) == "host-1-0"


def test_a_second_connection_claiming_a_live_name_is_refused(server):  # noqa: F811
    ep = server.reporter.endpoint
    live = Peer(ep, b"w1~" + b"a" * 16)
    assert live.hello().kind == P.WELCOME
    thief = Peer(ep, b"w1~" + b"b" * 16)
    twin = Peer(ep, b"w1~" + b"a" * 16)  # even the exact routing id of the live one
    try:
        refused = thief.hello()
        assert refused.kind == P.ERROR and refused.body["reason"] == "identity"
        assert "a live worker already uses the name w1" in refused.body["detail"]
        twin.send(Message(P.HELLO, body={"host": "h", "pid": 1, "signature": ""}))
        assert twin.answered() is None  # ZeroMQ itself refuses a duplicate routing id
        assert live.gradient(server).kind == P.PARAMS  # the live worker's traffic is its own
        assert server.counters.rejected["identity"] == 1
        rows = server.reporter.status()["workers"]
        assert [r["name"] for r in rows] == ["w1"]  # the token is never shown
    finally:
        for p in (live, thief, twin):
            p.close()


def test_a_closed_connection_is_forgotten_at_once_and_its_name_is_free(server):  # noqa: F811
    ep = server.reporter.endpoint
    first = Peer(ep, routing_id("w2"))
    assert first.hello().kind == P.WELCOME
    first.close()
    deadline = time.monotonic() + 2.0
    while len(server.roster) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert len(server.roster) == 0  # not after --heartbeat-timeout (30 s here)
    again = Peer(ep, routing_id("w2"))
    try:
        welcome = again.hello()
        assert welcome.kind == P.WELCOME and welcome.body["slot"] == 0  # its slot kept
    finally:
        again.close()


def test_hellos_are_paced_per_connection_and_in_all(server):  # noqa: F811
    ep = server.reporter.endpoint
    one = Peer(ep, routing_id("pace"))
    try:
        kinds = [one.hello().kind for _ in range(4)]
        assert kinds == [P.WELCOME, P.ERROR, P.ERROR, P.ERROR]
        assert server.counters.rejected["busy"] == 3
    finally:
        one.close()
    peers = [Peer(ep, routing_id(f"flood{i}")) for i in range(100)]
    t0 = time.monotonic()
    try:
        for p in peers:
            p.send(Message(P.HELLO, body={"host": "h", "pid": 1, "signature": ""}))
        replies = [p.answered(5.0) for p in peers]
        elapsed = time.monotonic() - t0
    finally:
        for p in peers:
            p.close()
    welcomes = sum(r is not None and r.kind == P.WELCOME for r in replies)
    busy = sum(r is not None and r.body.get("reason") == "busy" for r in replies)
    assert welcomes + busy == 100
    assert welcomes <= HELLO_BURST + 20.0 * elapsed + 1 and busy >= 100 - welcomes


@pytest.fixture
def curve_server(tmp_path, port):
    torch.manual_seed(0)
    generate(str(tmp_path / "keys"), 2)
    keys = server_keys(str(tmp_path / "keys"))
    cfg = config(env="CartPole-v1", hidden=[16], envs_per_worker=2, t_max=4,
                 total_steps=10**9, target_return=None, heartbeat_timeout=30.0)
    info = env_info(cfg.env)
    model = build_model(cfg, info.observation_space, info.action_space)
    sig = model_signature(model, signature_extra(cfg, info.observation_space, info.action_space))
    folder = RunDir(tmp_path / "run")
    folder.create("")
    run = LearnerRun(folder, cfg, A3CRule(model, cfg, info), sig, StopRules(cfg.stop, None))
    run.run_id = "run-1"
    ctx = zmq.Context()
    auth = start_authenticator(ctx, keys)
    sock, endpoint = bind_router(ctx, f"tcp://127.0.0.1:{port}", max_bytes=1 << 20, curve=keys)
    srv = make_server(run, sock, endpoint, max_bytes=1 << 20, log=lambda text: None)
    thread = threading.Thread(target=srv.serve, daemon=True)
    thread.start()
    yield srv, tmp_path / "keys"
    srv.stop.request("test")
    thread.join(5)
    srv.monitor.close()
    sock.close(0)
    auth.stop()
    ctx.term()


def test_under_curve_a_name_is_bound_to_its_key(curve_server):
    srv, keys = curve_server
    ep = srv.reporter.endpoint
    k0, k1 = client_keys(str(keys), "worker-0"), client_keys(str(keys), "worker-1")
    w0 = Peer(ep, routing_id("worker-0"), k0)
    impostor = Peer(ep, routing_id("worker-0"), k1)  # another allowlisted key, w0's name
    try:
        assert w0.hello().kind == P.WELCOME
        refused = impostor.hello()
        assert refused.kind == P.ERROR and refused.body["reason"] == "identity"
        assert w0.gradient(srv).kind == P.PARAMS  # worker-0 was not knocked off
        w0.close()
        deadline = time.monotonic() + 2.0
        while len(srv.roster) and time.monotonic() < deadline:
            time.sleep(0.02)
        # gone now, but its name stays bound to its key for the run
        time.sleep(0.6)  # (one hello per connection per 0.5 s)
        assert impostor.hello().body["reason"] == "identity"
        back = Peer(ep, routing_id("worker-0"), k0)  # the real worker, reconnected
        try:
            assert back.hello().kind == P.WELCOME
        finally:
            back.close()
        assert srv.counters.rejected["identity"] == 2
    finally:
        w0.close()
        impostor.close()


def test_under_curve_the_same_key_on_a_new_connection_is_the_same_worker(curve_server):
    srv, keys = curve_server
    ep = srv.reporter.endpoint
    k0 = client_keys(str(keys), "worker-0")
    first, second = Peer(ep, routing_id("worker-0"), k0), Peer(ep, routing_id("worker-0"), k0)
    try:
        assert first.hello().kind == P.WELCOME
        assert second.hello().kind == P.WELCOME  # a reconnect before the old one closed
        assert len(srv.roster) == 1 and srv.counters.rejected["identity"] == 0
    finally:
        first.close()
        second.close()
