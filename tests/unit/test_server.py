"""The learner's socket loop over a real loopback socket, driven by a hand-made worker."""

from __future__ import annotations

import time

import numpy as np
import pytest

from a3c.wire import protocol as P
from a3c.wire.protocol import Message
from learner.a3c import A2CRule, A3CRule
from tests.helpers import FakeWorker, grad_msg, serving
from workers.worker import Session


def test_welcome_carries_config_and_parameters_and_sync_makes_them_equal(server, worker):
    welcome = worker.hello()
    assert welcome.kind == P.WELCOME and welcome.run_id == "run-1" and welcome.version == 0
    assert welcome.body["config"]["env"] == "CartPole-v1"
    session = Session(welcome)
    try:
        np.testing.assert_array_equal(session.flat.numpy(), server.rule.params())
        # one real gradient: the learner steps, replies with new parameters, the worker syncs
        tensors, losses, steps = session.agent.produce(None)
        before = server.rule.params().copy()
        worker.send(Message(P.GRADIENTS, run_id="run-1", version=0, tensors=tensors,
                            body=P.Stats(steps=steps, losses=losses).to_body()))
        reply = worker.recv()
        assert reply.kind == P.PARAMS and reply.version == 1 and reply.seq == worker.seq
        assert not np.array_equal(server.rule.params(), before)
        session.load(reply)
        np.testing.assert_array_equal(session.flat.numpy(), server.rule.params())
        assert server.counters.env_steps == steps and server.counters.updates == 1
    finally:
        session.close()


def test_bad_messages_get_error_replies_counters_and_never_touch_the_model(server, worker):
    n = server.rule.numel
    worker.send(grad_msg(run_id="", tensors={"grad": np.zeros(n, np.float32)}))
    assert worker.recv().body["reason"] == "unknown_worker"  # never welcomed
    worker.hello()
    params, version = server.rule.params().copy(), server.rule.version
    bad = [
        (grad_msg(run_id="other", tensors={"grad": np.zeros(n, np.float32)}), "run_id"),
        (grad_msg(tensors={"grad": np.zeros(n + 1, np.float32)}), "shape"),
        # float16 and bfloat16 gradients are --wire-dtype formats (decoded to float32)
        (grad_msg(tensors={"grad": np.zeros(n, np.int32)}), "dtype"),
        (grad_msg(tensors={"grad": np.zeros(n, np.float64)}), "dtype"),
        (grad_msg(tensors={"grad": np.full(n, np.nan, np.float32)}), "nonfinite"),
        (grad_msg(tensors={"grad": np.zeros(n, np.float32), "x": np.zeros(1)}), "shape"),
        (grad_msg(tensors={"grad": np.zeros(n, np.float32)}, body={"steps": -5}), "body"),
        (grad_msg(kind=P.PARAMS, tensors={}), "unexpected"),
        (Message(P.STATS, run_id="run-1", body={"episodes": [[1.0]]}), "body"),
    ]
    for msg, want in bad:
        worker.send(msg)
        reply = worker.recv()
        assert reply.kind == P.ERROR and reply.body["reason"] == want, (want, reply.body)
    worker.send_frames([b"\x00random bytes"])
    assert worker.recv().body["reason"] == "msgpack"
    worker.send_frames([msgpack_header_with_version(99)])
    assert worker.recv().body["reason"] == "version"
    np.testing.assert_array_equal(server.rule.params(), params)
    assert server.rule.version == version
    counts = dict(server.counters.rejected)
    assert counts == {"unknown_worker": 1, "run_id": 1, "shape": 2, "dtype": 2, "nonfinite": 1,
                      "body": 2, "unexpected": 1, "msgpack": 1, "version": 1}


def msgpack_header_with_version(v: int) -> bytes:
    import msgpack

    return msgpack.packb({"p": v, "k": "hello", "r": "", "w": "", "s": 0, "v": 0, "b": {},
                          "t": []})


def test_wrong_model_signature_is_refused(server, worker):
    reply = worker.hello(signature="0000000000000000")
    assert reply.kind == P.ERROR and reply.body["reason"] == "signature"
    assert len(server.roster) == 0


def test_episodes_drive_the_stop_rule(server, worker):
    worker.hello()
    server.stop.target = 10.0
    server.stop.cfg.target_window = 3
    server.stop.confirm = False  # --stop-on window
    # CartPole: a return is its length (reward 1 per step)
    worker.send(Message(P.STATS, run_id="run-1", body={"episodes": [[12.0, 12], [9.0, 9]]}))
    time.sleep(0.3)
    assert server.stop.reason is None  # only 2 of 3 episodes
    worker.send(Message(P.STATS, run_id="run-1", body={"episodes": [[11.0, 11]]}))
    deadline = time.time() + 5
    while server.stop.reason is None and time.time() < deadline:
        time.sleep(0.05)
    assert server.stop.reason == "target" and server.counters.episodes == 3


def confirm_share(server, worker, returns: list[float]) -> Message:
    """The next payload's answer is the confirmation's share; play it with ``returns``."""
    n = server.rule.numel
    worker.send(grad_msg(version=server.rule.version, tensors={"grad": np.zeros(n, np.float32)}))
    share = worker.recv()
    assert share.kind == P.EVAL and share.body["episodes"] == len(returns), share
    episodes = [P.Episode(r, 10) for r in returns]
    worker.send(Message(P.EVALUATED, run_id="run-1", body=P.evaluated_body(share.body["id"],
                                                                           episodes)))
    return worker.recv()


def test_a_window_at_the_target_is_confirmed_by_an_evaluation_before_the_run_stops(server,
                                                                                   worker):
    worker.hello()
    server.stop.target = 10.0
    server.stop.cfg.target_window = 3
    server.stop.cfg.eval_episodes = server.evaluator.cfg.stop.eval_episodes = 2
    episodes = {"episodes": [[12.0, 12], [12.0, 12], [11.0, 11]]}
    worker.send(Message(P.STATS, run_id="run-1", body=episodes))
    wait_until(lambda: server.evaluator.current is not None)
    assert server.evaluator.current.kind == "confirm" and server.stop.reason is None
    # the evaluation falls short: training goes on, and the next check waits for a new window
    assert confirm_share(server, worker, [4.0, 6.0]).kind == P.PARAMS
    wait_until(lambda: server.stop.confirmations)
    assert server.stop.reason is None
    assert server.stop.confirmations == [{"env_steps": 0, "version": 0, "window": 35 / 3,
                                          "eval_mean": 5.0,
                                          "episodes": 2, "passed": False}]
    worker.send(Message(P.STATS, run_id="run-1", body=episodes))
    time.sleep(0.6)
    assert server.evaluator.current is None  # 3 of the 5 new episodes it waits for
    worker.send(Message(P.STATS, run_id="run-1", body={"episodes": [[13.0, 13], [13.0, 13]]}))
    wait_until(lambda: server.evaluator.current is not None)
    snapshot = server.evaluator.current.params.copy()
    confirm_share(server, worker, [15.0, 11.0])
    wait_until(lambda: server.stop.reason is not None)
    assert server.stop.reason == "target" and server.stop.confirmations[-1]["passed"]
    assert server.confirmation is not None
    np.testing.assert_array_equal(server.confirmation.params, snapshot)
    assert [e.ret for e in server.confirmation.episodes()] == [15.0, 11.0]


def test_a_worker_of_this_run_is_taken_back_without_hello(server, worker):
    """After a learner restart (or being forgotten) a worker's payload carrying this run's id
    is judged by the staleness rules: here it claims a version the learner never reached."""
    n = server.rule.numel
    worker.send(grad_msg(version=5, tensors={"grad": np.ones(n, np.float32)},
                         body=P.Stats(steps=7).to_body()))
    reply = worker.recv()
    assert reply.kind == P.PARAMS and reply.version == 0  # dropped as from the future
    assert server.counters.dropped_stale == 1 and server.counters.env_steps == 7
    assert [e.name for _, e in server.roster.entries()] == ["w-test"]
    worker.send(grad_msg(version=0, tensors={"grad": np.ones(n, np.float32)}))
    assert worker.recv().version == 1


def test_hellos_beyond_max_workers_are_refused(server):
    server.roster.max_workers = 2
    clients = [FakeWorker(server.reporter.endpoint, f"w{i}") for i in range(3)]
    try:
        kinds = [c.hello().kind for c in clients]
        assert kinds == [P.WELCOME, P.WELCOME, P.ERROR]
        assert server.counters.rejected["full"] == 1 and len(server.roster) == 2
    finally:
        for c in clients:
            c.close()


def test_a_payload_held_at_a_synchronous_step_does_not_end_the_run(tmp_path, port):
    """A2C: the first worker's gradient brings the env steps past the budget, but it waits
    for the second one's; the run must not stop on the held payload (whether it did would
    depend on when the learner's periodic check fell), only on the step taken with both."""
    srv = next(gen := serving(tmp_path, port, A2CRule, algo="a2c", total_steps=5,
                              sync_timeout=5.0))
    clients = [FakeWorker(srv.reporter.endpoint, f"w{i}") for i in range(2)]
    try:
        for c in clients:
            c.hello()
        n = srv.rule.numel
        clients[0].send(grad_msg(tensors={"grad": np.ones(n, np.float32)},
                                 body=P.Stats(steps=8).to_body()))
        time.sleep(4 * 0.25 + 0.5)  # several periodic ticks of the learner
        assert srv.counters.env_steps == 8 and srv.counters.updates == 0
        assert srv.stop.reason is None
        clients[1].send(grad_msg(tensors={"grad": np.ones(n, np.float32)},
                                 body=P.Stats(steps=8).to_body()))
        assert clients[0].recv().version == 1 and clients[1].recv().version == 1
        deadline = time.time() + 5
        while srv.stop.reason is None and time.time() < deadline:
            time.sleep(0.05)
        assert srv.stop.reason == "total_steps" and srv.counters.updates == 1
    finally:
        for c in clients:
            c.close()
        next(gen, None)


def wait_until(pred, seconds=5.0):
    deadline = time.time() + seconds
    while not pred() and time.time() < deadline:
        time.sleep(0.02)
    return pred()


def test_env_faults_in_a_report_are_counted_shown_once_and_kept_going(server, worker):
    worker.hello()
    n = server.rule.numel
    faults = [(3, "ZeroDivisionError: division by zero (in step)", 2),
              (5, "a reward of NaN or Inf (in step)", 1)]
    for _ in range(2):
        worker.send(grad_msg(tensors={"grad": np.zeros(n, np.float32)},
                             body=P.Stats(steps=8, env_errors=faults).to_body()))
        assert worker.recv().kind == P.PARAMS
    assert server.counters.env_errors == 6 and server.stop.reason is None
    status = server.reporter.status()
    assert status["env_errors"] == 6
    assert [(f["why"], f["env"], f["count"]) for f in status["env_faults"]] == [
        ("ZeroDivisionError: division by zero (in step)", 3, 4),
        ("a reward of NaN or Inf (in step)", 5, 2)]
    # a malformed fault list is a rejected message, as any bad body
    worker.send(grad_msg(tensors={"grad": np.zeros(n, np.float32)},
                         body={"steps": 8, "env_errors": [[3, "", 1]]}))
    assert worker.recv().body["reason"] == "body"


def test_under_env_errors_fail_the_first_fault_stops_the_run(tmp_path, port):
    srv = next(gen := serving(tmp_path, port, A3CRule, total_steps=10**9, env_errors="fail"))
    w = FakeWorker(srv.reporter.endpoint)
    try:
        w.hello()
        w.send(grad_msg(tensors={"grad": np.zeros(srv.rule.numel, np.float32)},
                        body=P.Stats(steps=8, env_errors=[(1, "KeyError: 'x' (in step)", 1)]
                                     ).to_body()))
        assert wait_until(lambda: srv.stop.reason == "env_error")
        assert srv.run.fault == "the env failed (worker w-test, env 1): KeyError: 'x' (in step)"
    finally:
        w.close()
        next(gen, None)


def test_a_worker_whose_env_cannot_go_on_is_told_to_stop_and_the_run_stops(server, worker):
    worker.hello()
    worker.send(Message(P.ERROR, run_id="run-1",
                        body={"reason": "env_fault", "detail": "making X failed on h: boom"}))
    reply = worker.recv()
    assert reply.kind == P.STOP and reply.body["reason"] == "env_error"
    assert server.run.fault == "the env failed (worker w-test): making X failed on h: boom"


def test_a_worker_whose_payloads_are_all_rejected_stops_the_run_after_the_patience(
        tmp_path, port):
    srv = next(gen := serving(tmp_path, port, A3CRule, total_steps=10**9, reject_patience=1.0))
    w = FakeWorker(srv.reporter.endpoint)
    try:
        w.hello()
        n = srv.rule.numel
        w.send(grad_msg(tensors={"grad": np.full(n, np.nan, np.float32)}))
        assert w.recv().body["reason"] == "nonfinite"
        # an accepted payload in between restarts the patience
        time.sleep(0.6)
        w.send(grad_msg(tensors={"grad": np.zeros(n, np.float32)}))
        assert w.recv().kind == P.PARAMS
        time.sleep(0.6)
        assert srv.stop.reason is None
        started = time.time()
        while srv.stop.reason is None and time.time() - started < 5:
            w.send(grad_msg(tensors={"grad": np.full(n, np.nan, np.float32)}))
            if w.sock.poll(2000):  # (no reply once the run stopped)
                assert w.recv().body["reason"] == "nonfinite"
            time.sleep(0.1)
        assert srv.stop.reason == "rejected" and time.time() - started >= 0.9
        assert srv.run.fault.startswith("every payload of worker w-test was rejected for ")
        assert "the last: nonfinite: " in srv.run.fault
        said = srv.reporter.status()["rejections"]
        assert [(r["reason"], r["worker"]) for r in said] == [("nonfinite", "w-test")]
    finally:
        w.close()
        next(gen, None)


def test_a_heartbeat_inside_a_slow_step_shows_the_worker_slow_until_its_payload(
        server, worker):
    worker.hello()
    worker.send(Message(P.HEARTBEAT, run_id="run-1", body={"slow_s": 12.5}))
    assert wait_until(lambda: [r["state"] for r in server.reporter.status()["workers"]]
                      == ["slow"])
    assert server.reporter.status()["workers"][0]["slow_s"] == 12.5
    worker.send(grad_msg(tensors={"grad": np.zeros(server.rule.numel, np.float32)}))
    assert worker.recv().kind == P.PARAMS
    row = server.reporter.status()["workers"][0]
    assert row["state"] == "training" and row["slow_s"] is None


def test_a_large_message_is_decoded_on_the_decoders_thread_and_a_small_one_when_handled():
    """The socket loop's look-ahead: a gradient of a Pong-sized model is checked (its NaN scan
    and norm) on another thread while the previous one is applied; bad input still raises
    ProtocolError where it is handled."""
    import threading

    from learner import server as S

    seen: list[str] = []
    real = S.decode

    def spy(frames, **kw):
        seen.append(threading.current_thread().name)
        return real(frames, **kw)

    decoder = S.Decoder(256 << 20)
    S.decode = spy
    try:
        big = np.ones(S.OFF_THREAD_BYTES // 4, np.float32)
        got = decoder.submit(P.encode(Message(P.GRADIENTS, tensors={"grad": big})))()
        assert got.norms["grad"] == float(np.sqrt(big.size))
        small = decoder.submit(P.encode(Message(P.GRADIENTS, tensors={"grad": big[:10]})))
        assert len(seen) == 1  # not decoded until handled
        assert small().tensors["grad"].size == 10
        bad = big.copy()
        bad[7] = np.nan
        with pytest.raises(P.ProtocolError, match="nonfinite"):
            decoder.submit(P.encode(Message(P.GRADIENTS, tensors={"grad": bad})))()
    finally:
        S.decode = real
        decoder.close()
    assert seen[0].startswith("decode") and seen[1] == threading.main_thread().name
