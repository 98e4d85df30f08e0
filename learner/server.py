"""The learner's socket loop: polling, handshakes, dispatch, replies and the stop.

No learning math lives here: the update rule gets validated arrays and returns what it did
(an ``Outcome``), which the loop books. Every message is decoded and validated before anything
else; a bad one gets an error reply and a counter, and never reaches the rule. The parts
around the loop each have one job: the roster of workers (learner.roster), the stop rules
(learner.stoprules), the run's counters and checkpoints (learner.run), and what is shown
(learner.reporting).
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable

import numpy as np
import zmq
from zmq.utils.monitor import recv_monitor_message

from a3c.algorithms import Algorithm, algorithm
from a3c.metrics import MetricsLogger
from a3c.protocol import (
    ERROR,
    EVALUATED,
    HEARTBEAT,
    HELLO,
    PARAMS,
    STATS,
    STOP,
    WELCOME,
    Message,
    ProtocolError,
    Stats,
    decode,
    error_message,
    parse_evaluated,
    parse_stats,
)
from a3c.settings import nested
from a3c.transport import name_of, recv, send
from learner.base import Outcome
from learner.evaluation import Evaluation, Evaluator
from learner.normstats import NormStats
from learner.reporting import Reporter
from learner.roster import Roster, WorkerEntry
from learner.run import LearnerRun
from learner.trust import Trust

DRAIN_LIMIT = 256  # messages handled per poll before replies are flushed
PERIODIC_S = 0.25
# hellos: one per connection per HELLO_GAP_S, and a bucket of HELLO_BURST welcomes refilled at
# HELLO_RATE a second for all connections together; beyond them a hello gets a short 'busy'
# error, not a welcome with the parameters
HELLO_GAP_S = 0.5
HELLO_RATE = 20.0
HELLO_BURST = 64.0
MONITORED = (zmq.EVENT_DISCONNECTED | zmq.EVENT_HANDSHAKE_FAILED_AUTH
             | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL)
EVAL_SEED_OFFSET = 1_000_000  # evaluation envs never share the training envs' seeds


class LearnerServer:
    """Serves one run on a bound ROUTER until a stop rule fires (or ``stop.request``)."""

    def __init__(self, sock: zmq.Socket, algo: Algorithm, run: LearnerRun, roster: Roster,
                 reporter: Reporter, evaluator: Evaluator, trust: Trust, *, max_bytes: int,
                 log: Callable[[str], None]):
        self.sock = sock
        self.algo = algo
        self.run = run
        self.rule = run.rule
        self.rule.slot_of = self._slot_of
        self.stop = run.stop
        self.counters = run.counters
        self.roster = roster
        self.reporter = reporter
        self.evaluator = evaluator
        self.trust = trust
        self.norms = NormStats(run.rule.model.norm, algo, run.cfg, run.rule.env)
        self.max_bytes = max_bytes
        self.log = log
        self.config_body = nested(run.cfg)  # sent in every welcome
        self.waiting: dict[bytes, int] = {}  # worker -> seq of its unanswered payload
        self.replies: dict[bytes, int] = {}  # answers due at the next flush
        self.last_periodic = 0.0
        self.final = False  # training is over: payloads are answered, not learned from
        # disconnects forget workers at once; failed handshakes (CURVE) are counted
        self.monitor: zmq.Socket | None = sock.get_monitor_socket(MONITORED)
        self.last_hello: dict[bytes, float] = {}
        self.hello_tokens, self.hello_refill = HELLO_BURST, time.monotonic()
        self.handshake_logged = 0.0
        self.peer: tuple[str | None, int | None] = (None, None)  # of the message in hand
        self.curve = bool(sock.getsockopt(zmq.CURVE_SERVER))  # senders carry a ZAP User-Id
        self.closing: set[int] = set()  # connections of workers told to stop, still open

    def close(self) -> None:
        """Stop the socket monitor (before the socket and its context close)."""
        if self.monitor is not None:
            self.sock.disable_monitor()
            self.monitor.close(0)
            self.monitor = None

    def serve(self) -> str:
        """Run until stopped; returns the stop reason."""
        self.run.begin()
        self.log(f"run {self.run.run_id} listening on {self.reporter.endpoint}")
        while self.stop.reason is None:
            self.pump()
            now = time.monotonic()
            if now - self.last_periodic >= PERIODIC_S:
                self.periodic(now)
        self.counters.train_wall_s = self.run.wall_s()
        assert self.stop.reason is not None
        return self.stop.reason

    def pump(self) -> None:
        """Handle what arrives within 50 ms (up to DRAIN_LIMIT messages), then reply."""
        self.watch()
        if self.sock.poll(50, zmq.POLLIN):
            for _ in range(DRAIN_LIMIT):
                try:
                    frames = recv(self.sock)
                except zmq.Again:
                    break
                self.handle(frames)
                if self.stop.reason is not None and not self.final:
                    break
            self.flush_replies()

    def watch(self) -> None:
        """Socket monitor events: a closed connection forgets its workers now (a synchronous
        step goes on without them at once); a failed handshake is counted and logged (at most
        once a minute)."""
        while self.monitor is not None and self.monitor.poll(0):
            event = recv_monitor_message(self.monitor)
            if event["event"] == zmq.EVENT_DISCONNECTED:
                self.closing.discard(int(event["value"]))
                for identity in self.roster.disconnected(int(event["value"])):
                    self.waiting.pop(identity, None)
                    self.last_hello.pop(identity, None)
                continue
            self.counters.rejected["handshake"] += 1
            now = time.monotonic()
            if now - self.handshake_logged >= 60.0:
                self.handshake_logged = now
                self.log(f"a connection failed its handshake (a client without an allowlisted "
                         f"CURVE key?); {self.counters.rejected['handshake']} so far")

    def handle(self, frames: list[zmq.Frame]) -> None:
        """Decode, validate and dispatch one message; never raises on bad input."""
        identity = frames[0].bytes
        self.peer = _peer(frames, self.curve)
        try:
            msg = decode(frames[1:], max_bytes=self.max_bytes)
            self.reporter.interval.bytes_in += msg.nbytes
            self.dispatch(identity, msg)
        except ProtocolError as e:
            self.reject(identity, e)
        except Exception:  # a bug, not bad input: report it and keep serving
            self.counters.rejected["internal"] += 1
            self.log("internal error handling a message:\n" + traceback.format_exc())

    def reject(self, identity: bytes, err: ProtocolError) -> None:
        rejected = self.counters.rejected
        rejected[err.reason] += 1
        if sum(rejected.values()) <= 20 or err.reason in ("signature", "version"):
            self.log(f"rejected a message from {name_of(identity)!r}: {err}")
        self._send(identity, error_message(err.reason, err.detail, run_id=self.run.run_id))

    def dispatch(self, identity: bytes, msg: Message) -> None:
        if msg.kind == HELLO:
            self.on_hello(identity, msg)
            return
        entry = self.known(identity, msg)
        if msg.kind == self.algo.payload and self.final:
            self.replies[identity] = msg.seq  # its answer: an evaluation share, or stop
        elif msg.kind == self.algo.payload:
            self.on_payload(identity, entry, msg)
        elif msg.kind == HEARTBEAT:  # known() marked it seen; it may say how far it evaluated
            self.evaluator.progress(identity, msg.body.get("eval_id"), msg.body.get("eval_done"))
        elif msg.kind == EVALUATED:
            self.on_evaluated(identity, msg)
        elif msg.kind == STATS:
            stats = parse_stats(msg.body)
            self.trust.episodes(stats, None, entry.backing)
            self.record(entry, stats)
        elif msg.kind == ERROR:
            self.log(f"worker {entry.name} reports: {msg.body.get('detail', msg.body)}")
        else:
            raise ProtocolError("unexpected", f"a learner does not accept {msg.kind!r}")

    def known(self, identity: bytes, msg: Message) -> WorkerEntry:
        """The entry of the worker sending a message of this run.

        A worker this process has not welcomed but that carries this run's id was welcomed
        before: by this learner before it forgot the worker (missed heartbeats), or by this
        run's learner before a restart from checkpoint. It is taken back as it is, and its
        payload judged by the normal staleness rules.
        """
        if not msg.run_id:
            raise ProtocolError("unknown_worker", "say hello first")
        if msg.run_id != self.run.run_id:
            raise ProtocolError("run_id", f"run {msg.run_id!r} is not this run "
                                          f"({self.run.run_id})")
        user_id, fd = self.peer
        return self.roster.admit(identity, verb="rejoined", user_id=user_id, fd=fd)

    def on_hello(self, identity: bytes, msg: Message) -> None:
        body = msg.body
        sig = body.get("signature", "")
        host, pid = body.get("host", ""), body.get("pid", 0)
        if not isinstance(sig, str) or not isinstance(host, str) or not isinstance(pid, int):
            raise ProtocolError("body", "hello needs host (str), pid (int), signature (str)")
        if sig and sig != self.run.signature:
            raise ProtocolError("signature", f"model signature {sig} differs from the "
                                             f"learner's {self.run.signature}")
        if msg.tensors:
            raise ProtocolError("shape", "hello carries no tensors")
        if self.stop.reason is not None:
            self._send(identity, Message(STOP, run_id=self.run.run_id, seq=msg.seq,
                                         body={"reason": self.stop.reason}))
            return
        self.pace_hello(identity)
        user_id, fd = self.peer
        entry = self.roster.admit(identity, host=host, pid=pid, user_id=user_id, fd=fd)
        entry.version = self.rule.version
        body = {"config": self.config_body, "signature": self.run.signature,
                "slot": entry.slot}
        self._send(identity, Message(WELCOME, run_id=self.run.run_id, seq=msg.seq,
                                     version=self.rule.version, body=body,
                                     tensors={"params": self.rule.params()}), copy=True)

    def pace_hello(self, identity: bytes) -> None:
        """ProtocolError 'busy' for a hello too soon after this connection's last one, or
        beyond the welcomes all connections may get now (each welcome carries the model)."""
        now = time.monotonic()
        if now - self.last_hello.get(identity, -math.inf) < HELLO_GAP_S:
            raise ProtocolError("busy", f"one hello per {HELLO_GAP_S}s per connection")
        self.hello_tokens = min(HELLO_BURST,
                                self.hello_tokens + (now - self.hello_refill) * HELLO_RATE)
        self.hello_refill = now
        if self.hello_tokens < 1.0:
            raise ProtocolError("busy", "too many hellos now; try again in a second")
        self.hello_tokens -= 1.0
        self.last_hello[identity] = now
        if len(self.last_hello) > 4 * self.roster.max_workers:  # bounded memory
            self.last_hello = {i: t for i, t in self.last_hello.items()
                               if now - t < HELLO_GAP_S}

    def _slot_of(self, identity: bytes) -> int:
        entry = self.roster.get(identity)
        return entry.slot if entry is not None else self.roster.max_workers

    def on_payload(self, identity: bytes, entry: WorkerEntry, msg: Message) -> None:
        """Gradients, a rollout or transitions: validated in full, then given to the rule
        (and its normalization statistics merged)."""
        deltas = self.norms.take(msg)
        self.rule.check(msg)
        stats = parse_stats(msg.body)
        stats.steps = self.trust.steps(msg, stats)
        self.norms.check_counts(deltas, msg, stats)
        self.trust.episodes(stats, stats.steps, entry.backing)
        self.norms.merge(deltas)
        self.record(entry, stats)
        self.reporter.interval.add_losses(stats.losses)
        entry.state = "training"
        self.waiting[identity] = msg.seq
        # the workers playing an evaluation share do not train now
        training = self.roster.live() - self.evaluator.busy()
        self.apply(self.rule.submit(identity, msg, self.run.progress(), training))

    def on_evaluated(self, identity: bytes, msg: Message) -> None:
        """A worker's evaluation episodes; answered with parameters (or, at the end, STOP)."""
        ident, episodes = parse_evaluated(msg.body)
        accepted = self.evaluator.report(identity, ident, episodes)
        if not accepted and not 0 < ident < self.evaluator.ids:  # not a superseded one
            raise ProtocolError("unexpected", f"no evaluation share {ident} of "
                                              f"{len(episodes)} episodes is open for this worker")
        self.replies[identity] = msg.seq

    def apply(self, outcome: Outcome) -> None:
        """Count what the rule did, queue replies to the workers it released."""
        c = self.counters
        c.updates += outcome.updates
        c.dropped_stale += outcome.dropped
        c.sync_missed += outcome.missed
        self.reporter.outcome(outcome)
        self.roster.credit(outcome.per_worker)
        for identity in outcome.release:
            seq = self.waiting.pop(identity, None)
            if seq is not None:
                self.replies[identity] = seq
        if outcome.updates:
            self.run.checkpoint_if_due(time.monotonic())
        if outcome.updates or outcome.release:
            self.stop.check(c.env_steps, self.run.wall_s())

    def record(self, entry: WorkerEntry, stats: Stats) -> None:
        """Count a worker's env steps and finished episodes."""
        self.counters.env_steps += stats.steps
        self.roster.record(entry, stats)
        self.reporter.interval.wait_s += stats.wait_s
        for ep in stats.episodes:
            self.counters.episodes += 1
            self.stop.add_return(ep.ret)
            self.reporter.episode(ep, entry.name)

    def flush_replies(self) -> None:
        """Answer every released worker: the newest parameters if its copy is older, else an
        acknowledgement carrying the version (and the run's env steps, for schedules)."""
        if not self.replies:
            return
        version = self.rule.version
        snapshot: np.ndarray | None = None
        body = {"env_steps": self.counters.env_steps}
        for identity, seq in self.replies.items():
            share = self.evaluator.request(identity, seq, self.run.run_id)
            if share is not None:
                self._send(identity, share)
                continue
            if self.final:
                self._stop(identity, seq)
                continue
            entry = self.roster.get(identity)
            tensors = {}
            if entry is None or entry.version < version:
                if snapshot is None:  # one copy, shared by every reply of this flush
                    snapshot = np.frombuffer(self.rule.params().tobytes(), dtype=np.float32)
                tensors = {"params": snapshot}
            if entry is not None:
                entry.version = version
            self._send(identity, Message(PARAMS, run_id=self.run.run_id, seq=seq,
                                         version=version, body=body, tensors=tensors))
        self.replies.clear()

    def _send(self, identity: bytes, msg: Message, copy: bool = False) -> None:
        try:
            self.reporter.interval.bytes_out += send(self.sock, msg, identity, copy=copy,
                                                     wire_dtype=self.run.cfg.run.wire_dtype)
        except zmq.ZMQError:
            self.counters.rejected["unroutable"] += 1  # the peer is gone or its queue is full

    def periodic(self, now: float) -> None:
        """Time passes: synchronous rules go on without late workers, silent workers are
        forgotten, the stop rules are checked, evaluations, metrics and checkpoints fall due."""
        self.last_periodic = now
        training = self.roster.live() - self.evaluator.busy()
        self.apply(self.rule.tick(now, training, self.run.progress()))
        self.flush_replies()
        if self.waiting:
            # payloads held at a synchronous step are counted but not learned from yet: the
            # step budget and the target are judged when that step is taken (apply), so that
            # where a seeded run ends does not depend on when this tick fell
            self.stop.check_time(self.run.wall_s())
        else:
            self.stop.check(self.counters.env_steps, self.run.wall_s())
        self.roster.forget_silent(now, self.run.cfg.run.heartbeat_timeout, self.waiting)
        self.evaluator.give_up(self.roster.live())
        cfg, c = self.run.cfg, self.counters
        ev = self.evaluator.tick(sorted(self.roster.live(), key=self._slot_of), c.env_steps,
                                 cfg.seed + EVAL_SEED_OFFSET + c.env_steps)
        if ev is not None:
            self.reporter.evaluated(ev)
            if self.evaluator.is_best(ev):
                try:
                    saved = f"saved {self.run.save_best(ev)}"
                except OSError as e:
                    self.run.write_failed("best.pt", e)
                    saved = "best.pt not written"
                self.log(f"best evaluation so far: {self.reporter.eval_line(ev)}; {saved}")
        self.reporter.periodic(now)
        self.run.checkpoint_if_due(now)
        if self.run.lock is not None:
            self.run.lock.refresh()

    def evaluate_final(self, episodes: int) -> Evaluation:
        """Training is over: spread ``episodes`` of the final evaluation over the live workers
        and wait until each share is played or given up (the caller plays what is missing)."""
        self.final = True
        cfg = self.run.cfg
        self.evaluator.current = None  # a periodic one still running is superseded
        ev = self.evaluator.start("final", sorted(self.roster.live(), key=self._slot_of), episodes,
                                  cfg.seed + EVAL_SEED_OFFSET, self.counters.env_steps,
                                  cfg.stop.eval_greedy)
        for identity, seq in list(self.waiting.items()):  # held at a barrier, or in flight
            self.replies[identity] = seq
        self.waiting.clear()
        self.flush_replies()
        while self.evaluator.current is not None and ev.open_shares():
            self.pump()
            now = time.monotonic()
            self.roster.forget_silent(now, cfg.run.heartbeat_timeout, ())
            self.evaluator.give_up(self.roster.live())
            self.reporter.periodic(now)
        self.evaluator.finished()
        return ev

    def _stop(self, identity: bytes, seq: int = 0) -> None:
        """Tell one worker the run is over (once: it exits when told)."""
        entry = self.roster.get(identity)
        if entry is not None and entry.state == "stopped":
            return
        self._send(identity, Message(STOP, run_id=self.run.run_id, seq=seq,
                                     body={"reason": self.stop.reason or "stopped"}))
        if entry is not None:
            entry.state = "stopped"

    def stop_workers(self) -> None:
        """Queue a STOP for every known worker not told yet (zmq sends them while the learner
        finishes)."""
        for identity, entry in self.roster.entries():
            self._stop(identity)
            if entry.fd is not None:
                self.closing.add(entry.fd)

    def drain_with_stop(self, seconds: float) -> None:
        """Answer STOP to whatever arrives for ``seconds`` (a hello or payload in flight), or
        until the connection of every worker told to stop has closed."""
        reason = self.stop.reason or "stopped"
        deadline = time.monotonic() + seconds
        poller = zmq.Poller()
        poller.register(self.sock, zmq.POLLIN)
        if self.monitor is not None:
            poller.register(self.monitor, zmq.POLLIN)
        while (remaining := deadline - time.monotonic()) > 0:
            self.watch()
            if self.monitor is not None and not self.closing:
                return
            ready = dict(poller.poll(max(1, int(remaining * 1000))))
            if self.sock not in ready:
                continue
            try:
                frames = recv(self.sock)
            except zmq.Again:
                continue
            self._send(frames[0].bytes, Message(STOP, run_id=self.run.run_id,
                                                body={"reason": reason}))


def _peer(frames: list[zmq.Frame], curve: bool) -> tuple[str | None, int | None]:
    """The sender's CURVE key (ZAP User-Id; None without CURVE) and socket descriptor."""
    user_id = None
    if curve:
        try:
            value = frames[-1].get("User-Id")
            user_id = value if isinstance(value, str) and value else None
        except zmq.ZMQError:
            pass
    fd: int | None
    try:
        fd = int(frames[-1].get(zmq.SRCFD))
    except (zmq.ZMQError, TypeError, ValueError):
        fd = None
    return user_id, fd


def make_server(run: LearnerRun, sock: zmq.Socket, endpoint: str, *, max_bytes: int,
                log: Callable[[str], None], max_workers: int = 1024,
                metrics: MetricsLogger | None = None, status_lines: bool = False
                ) -> LearnerServer:
    """The socket loop with its parts (roster, reporter) for one run on a bound socket."""
    roster = Roster(max_workers, log)
    evaluator = Evaluator(run.cfg, run.rule, log)
    reporter = Reporter(run, roster, evaluator, metrics, endpoint=endpoint, log=log,
                        lines=status_lines)
    algo = algorithm(run.cfg.algo)
    return LearnerServer(sock, algo, run, roster, reporter, evaluator,
                         Trust(algo, run.cfg, run.rule.env), max_bytes=max_bytes, log=log)
