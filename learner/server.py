"""The learner's socket loop: polling, handshakes, dispatch, replies and the stop.

No learning math lives here: the update rule gets validated arrays and returns what it did
(an ``Outcome``), which the loop books. Every message is decoded and validated before anything
else; a bad one gets an error reply and a counter, and never reaches the rule. The parts
around the loop each have one job: the roster of workers (learner.roster), the stop rules
(learner.stoprules), the run's counters and checkpoints (learner.run), and what is shown
(learner.reporting).
"""

from __future__ import annotations

import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from functools import partial

import numpy as np
import zmq

from a3c.config.algorithms import Algorithm, algorithm
from a3c.config.settings import nested
from a3c.runs.metrics import MetricsLogger
from a3c.wire.protocol import (
    ERROR,
    EVALUATED,
    HEARTBEAT,
    HELLO,
    MAX_FAULT_CHARS,
    PARAMS,
    SHARD,
    STATS,
    STOP,
    WELCOME,
    Episode,
    Message,
    ProtocolError,
    Stats,
    decode,
    error_message,
    parse_evaluated,
    parse_stats,
)
from a3c.wire.transport import name_of, recv, send
from learner.base import Outcome
from learner.connections import ConnectionMonitor, HelloPacer
from learner.dataparallel import RankLost
from learner.evaluation import Evaluation, Evaluator
from learner.normstats import Delta, NormStats
from learner.reporting import Reporter
from learner.roster import Roster, WorkerEntry
from learner.run import LearnerRun
from learner.trust import Trust

DRAIN_LIMIT = 256  # messages handled per poll before replies are flushed
OFF_THREAD_BYTES = 1 << 20  # messages this large are decoded on the decoder's thread
PERIODIC_S = 0.25
SHARDS_WAIT_SAY_S = 30.0  # how often the head says it still waits for its shards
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
        self.rule.slot_of = roster.slot_of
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
        self.confirmation: Evaluation | None = None  # the evaluation that confirmed "target"
        # a synchronous rule's episodes are booked when its step is taken, in slot order, so
        # that a seeded run's window (and where it stops) does not depend on arrival order
        self.synchronous = algo.synchronous(run.cfg)
        self.held: dict[bytes, tuple[str, list[Episode]]] = {}
        # and its payloads' normalization statistics are merged as its step is taken, in slot
        # order: a float64 merge in arrival order differs in the last bits run to run, and a
        # seeded PPO run with --norm-reward then drifted apart after some 30k env steps
        self.held_norms: dict[bytes, list[Delta]] = {}
        if self.synchronous:
            run.rule.on_take = self.merge_held_norms
        self.confirm_held: set[bytes] = set()  # played their confirmation share, wait for it
        self.pacer = HelloPacer(roster.max_workers)
        self.decoder = Decoder(max_bytes)
        self.backlog: deque[tuple[list[zmq.Frame], Callable[[], Message]]] = deque()
        self.shards = run.shards  # --learner-shards: the other slices' holders (None: one)

        def closed(fd: int) -> None:  # a closed connection forgets its workers at once
            for identity in roster.disconnected(fd):
                self.waiting.pop(identity, None)
                self.pacer.forget(identity)
            if self.shards is not None:
                self.shards.disconnected(fd)

        def failed() -> int:  # a failed handshake (CURVE) is counted
            self.counters.rejected["handshake"] += 1
            return self.counters.rejected["handshake"]

        self.monitor = ConnectionMonitor(sock, closed, failed, log)
        self.peer: tuple[str | None, int | None] = (None, None)  # of the message in hand
        self.in_hand: list[zmq.Frame] = []  # the frames of that message
        self.curve = bool(sock.getsockopt(zmq.CURVE_SERVER))  # senders carry a ZAP User-Id

    def serve(self) -> str:
        """Run until stopped; returns the stop reason."""
        self.run.begin()
        self.log(f"run {self.run.run_id} listening on {self.reporter.endpoint}")
        while self.stop.reason is None:
            try:
                self.pump()
                now = time.monotonic()
                if now - self.last_periodic >= PERIODIC_S:
                    self.periodic(now)
            except RankLost as e:  # a data-parallel learner rank died mid-update
                self.run.fault = str(e)
                self.log(f"error: {e}; the run stops (a final checkpoint of the head's "
                         "parameters is written; --resume continues it)")
                self.stop.request("learner_lost")
        self.counters.train_wall_s = self.run.wall_s()
        self.merge_held_norms(list(self.held_norms))
        self.book_held(list(self.held))
        assert self.stop.reason is not None
        return self.stop.reason

    def pump(self) -> None:
        """Handle what arrives within 50 ms (up to DRAIN_LIMIT messages), then reply. The
        next message is received and (if large) decoded on the decoder's thread while this
        one is applied: the optimizer's thread does not wait on the check of a gradient."""
        self.monitor.watch()
        if self.backlog or self.sock.poll(50, zmq.POLLIN):
            for _ in range(DRAIN_LIMIT):
                while len(self.backlog) < 2:  # one in hand, the next being decoded
                    try:
                        frames = recv(self.sock)
                    except zmq.Again:
                        break
                    self.backlog.append((frames, self.decoder.submit(frames[1:])))
                if not self.backlog:
                    break
                self.handle(*self.backlog.popleft())
                if self.stop.reason is not None and not self.final:
                    break  # what was received stays in the backlog for whoever pumps next
            held = self.rule.flush(self.run.progress())  # what arrived together, if held
            if held.release:
                self.apply(held)
            self.flush_replies()

    def handle(self, frames: list[zmq.Frame],
               decoded: Callable[[], Message] | None = None) -> None:
        """Decode (``decoded``: its result, from the decoder), validate and dispatch one
        message; never raises on bad input."""
        identity = frames[0].bytes
        self.peer = _peer(frames, self.curve)
        self.in_hand = frames
        try:
            msg = decoded() if decoded else decode(frames[1:], max_bytes=self.max_bytes)
            self.reporter.count_bytes(received=msg.nbytes)
            self.dispatch(identity, msg)
        except RankLost:
            raise  # not this message's fault: the run stops (serve)
        except ProtocolError as err:  # bad input: an error reply and a counter, nothing else
            rejected = self.counters.rejected
            rejected[err.reason] += 1
            if sum(rejected.values()) <= 20 or err.reason in ("signature", "version"):
                self.log(f"rejected a message from {name_of(identity)!r}: {err}")
            self.reporter.rejection(err.reason, err.detail, name_of(identity))
            self.roster.rejected(identity, f"{err.reason}: {err.detail}")
            self._send(identity, error_message(err.reason, err.detail, run_id=self.run.run_id))
        except Exception:  # a bug, not bad input: report it and keep serving
            self.counters.rejected["internal"] += 1
            self.log("internal error handling a message:\n" + traceback.format_exc())

    def dispatch(self, identity: bytes, msg: Message) -> None:
        if msg.kind == HELLO:
            self.on_hello(identity, msg)
            return
        if msg.kind == SHARD:
            if self.shards is None:
                raise ProtocolError("unexpected", "this learner has no shards "
                                                  "(--learner-shards 1)")
            if msg.body.get("op") != "join" and msg.run_id != self.run.run_id:
                raise ProtocolError("run_id", f"run {msg.run_id!r} is not {self.run.run_id}")
            address = _peer_address(self.in_hand)  # where a shard joins from (only then)
            self._send(identity, self.shards.on_message(identity, msg, self.peer, address,
                                                        self.run), copy=True)
            return
        entry = self.roster.known(identity, msg.run_id, self.run.run_id, self.peer)
        if msg.kind == self.algo.payload and self.final:
            self.replies[identity] = msg.seq  # its answer: an evaluation share, or stop
        elif msg.kind == self.algo.payload:
            self.on_payload(identity, entry, msg)
        elif msg.kind == HEARTBEAT:  # known() marked it seen; it may say how far it evaluated
            self.evaluator.progress(identity, msg.body.get("eval_id"), msg.body.get("eval_done"))
            self.roster.slow(entry, msg.body.get("slow_s"))
        elif msg.kind == EVALUATED:
            self.on_evaluated(identity, msg)
        elif msg.kind == STATS:
            stats = parse_stats(msg.body)
            self.trust.episodes(stats, None, entry.backing)
            self.record(entry, stats)
        elif msg.kind == ERROR:
            self.on_error(identity, entry, msg)
        else:
            raise ProtocolError("unexpected", f"a learner does not accept {msg.kind!r}")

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
            self._send(identity, stop_message(self.run.run_id, self.stop.reason, msg.seq))
            return
        if self.shards is not None and not self.shards.ready():  # asked to wait: not refused
            self._send(identity, error_message("busy", self.shards.waiting(),
                                               run_id=self.run.run_id, seq=msg.seq))
            return
        self.pacer.admit(identity)
        user_id, fd = self.peer
        entry = self.roster.admit(identity, host=host, pid=pid, user_id=user_id, fd=fd)
        entry.version = self.rule.version
        body = {"config": self.config_body, "signature": self.run.signature,
                "slot": entry.slot}
        if self.shards is not None:  # the worker sends each shard its slice of a gradient
            body["shards"] = self.shards.endpoints()
            body["part"] = list(self.rule.part)
        self._send(identity, Message(WELCOME, run_id=self.run.run_id, seq=msg.seq,
                                     version=self.rule.version, body=body,
                                     tensors={"params": self.rule.params()}), copy=True)

    def on_payload(self, identity: bytes, entry: WorkerEntry, msg: Message) -> None:
        """Gradients, a rollout or transitions: validated in full, then given to the rule
        (and its normalization statistics merged)."""
        deltas = self.norms.take(msg)
        self.rule.check(msg)
        stats = parse_stats(msg.body)
        entry.rejected_since = None  # (set again if what follows rejects it)
        stats.steps = self.trust.steps(msg, stats)
        self.norms.check_counts(deltas, msg, stats)
        self.trust.episodes(stats, stats.steps, entry.backing)
        if self.synchronous:
            self.held_norms.setdefault(identity, []).extend(deltas)
        else:
            self.norms.merge(deltas)
        self.record(entry, stats, book=not self.synchronous)
        if self.synchronous and stats.episodes:
            self.held.setdefault(identity, (entry.name, []))[1].extend(stats.episodes)
        self.reporter.interval.add_losses(stats.losses)
        entry.state = "training"
        self.waiting[identity] = msg.seq
        # the workers playing an evaluation share do not train now
        training = self.roster.live() - self.evaluator.busy()
        self.apply(self.rule.submit(identity, msg, self.run.progress(), training))

    def on_error(self, identity: bytes, entry: WorkerEntry, msg: Message) -> None:
        """A worker's own error: an env that cannot go on stops the run (told: stop)."""
        detail = msg.body.get("detail", msg.body)
        if msg.body.get("reason") != "env_fault" or not isinstance(detail, str):
            self.log(f"worker {entry.name} reports: {detail}")
            return
        self.env_faults(entry, [(-1, detail[:MAX_FAULT_CHARS], 1)], fatal=True)
        self._send(identity, stop_message(self.run.run_id, self.stop.reason, msg.seq))

    def env_faults(self, entry: WorkerEntry, faults: list[tuple[int, str, int]],
                   fatal: bool = False) -> None:
        """Count a worker's env faults and show each new one; under --env-errors fail (or
        one the worker cannot recover from) the run stops at the first."""
        for env, why, count in faults:
            self.counters.env_errors += count
            self.reporter.env_fault(entry.name, env, why, count)
        if faults and (fatal or self.run.cfg.run.env_errors == "fail") \
                and self.stop.reason is None:
            env, why, _ = faults[0]
            where = f"worker {entry.name}" + (f", env {env}" if env >= 0 else "")
            self.run.fault = f"the env failed ({where}): {why}"
            self.stop.request("env_error")

    def on_evaluated(self, identity: bytes, msg: Message) -> None:
        """A worker's evaluation episodes; answered with parameters (or, at the end, STOP)."""
        ident, episodes = parse_evaluated(msg.body)
        accepted = self.evaluator.report(identity, ident, episodes)
        if not accepted and not 0 < ident < self.evaluator.ids:  # not a superseded one
            raise ProtocolError("unexpected", f"no evaluation share {ident} of "
                                              f"{len(episodes)} episodes is open for this worker")
        ev = self.evaluator.current
        if accepted and ev is not None and ev.kind == "confirm":
            # a confirmation holds its workers until it is judged, and is judged as its last
            # share comes in: where a seeded synchronous run stops does not depend on timing
            self.waiting[identity] = msg.seq
            self.confirm_held.add(identity)
            if not ev.open_shares():
                self.evaluator.finished()
                self.on_confirmed(ev)
            return
        self.replies[identity] = msg.seq

    def apply(self, outcome: Outcome) -> None:
        """Count what the rule did, queue replies to the workers it released."""
        c = self.counters
        c.updates += outcome.updates
        c.applied += outcome.applied
        c.dropped_stale += outcome.dropped
        c.sync_missed += outcome.missed
        self.reporter.outcome(outcome)
        self.roster.credit(outcome.per_worker)
        for identity in outcome.release:
            seq = self.waiting.pop(identity, None)
            if seq is not None:
                self.replies[identity] = seq
        if self.held_norms:  # a released payload the step did not use (a stale one)
            self.merge_held_norms(outcome.release)
        if self.held:
            self.book_held(outcome.release)
        if outcome.updates:
            self.run.checkpoint_if_due(time.monotonic())
        if outcome.updates or outcome.release:
            self.stop.check(c.env_steps, self.run.wall_s())
            self.maybe_confirm()

    def merge_held_norms(self, workers: list[bytes]) -> None:
        """Merge the held normalization statistics of ``workers``, in slot order."""
        for identity in sorted(workers, key=self.roster.slot_of):
            self.norms.merge(self.held_norms.pop(identity, []))

    def book_held(self, workers: list[bytes]) -> None:
        """Book the held episodes of ``workers`` (a synchronous step's), in slot order."""
        for identity in sorted(workers, key=self.roster.slot_of):
            name, episodes = self.held.pop(identity, ("", []))
            self.book(name, episodes)

    def maybe_confirm(self) -> None:
        """Start the confirmation the stop rules ask for, if no evaluation is running."""
        if self.evaluator.current is None and self.stop.wants_confirmation():
            live = sorted(self.roster.live(), key=self.roster.slot_of)
            if live:
                self.confirm(live)

    def record(self, entry: WorkerEntry, stats: Stats, book: bool = True) -> None:
        """Count a worker's env steps and (``book``: now) its finished episodes."""
        self.counters.env_steps += stats.steps
        self.env_faults(entry, stats.env_errors)
        self.roster.record(entry, stats)
        self.reporter.interval.wait_s += stats.wait_s
        if book:
            self.book(entry.name, stats.episodes)

    def book(self, name: str, episodes: list[Episode]) -> None:
        """Count finished episodes; the stop rules judge the window after each."""
        for ep in episodes:
            self.counters.episodes += 1
            self.stop.add_return(ep.ret)
            self.reporter.episode(ep, name)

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
                if self.roster.tell_stop(identity):
                    self._send(identity, stop_message(self.run.run_id, self.stop.reason, seq))
                continue
            entry = self.roster.get(identity)
            tensors = {}
            if entry is None or entry.version < version:
                if snapshot is None:  # one copy, shared by every reply of this flush
                    snapshot = np.frombuffer(self.rule.owned().tobytes(), dtype=np.float32)
                tensors = {"params": snapshot}
            if entry is not None:
                entry.version = version
            self._send(identity, Message(PARAMS, run_id=self.run.run_id, seq=seq,
                                         version=version, body=body, tensors=tensors))
        self.replies.clear()

    def _send(self, identity: bytes, msg: Message, copy: bool = False) -> None:
        try:
            self.reporter.count_bytes(sent=send(self.sock, msg, identity, copy=copy,
                                                wire_dtype=self.run.cfg.run.wire_dtype))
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
        patience = self.run.cfg.run.reject_patience
        refused = self.roster.all_rejected(now, patience) if patience else None
        if refused is not None and self.stop.reason is None:
            self.run.fault = (f"every payload of worker {refused.name} was rejected for "
                              f"{now - (refused.rejected_since or now):.0f}s; the last: "
                              f"{refused.last_rejection}")
            self.stop.request("rejected")
        self.evaluator.give_up(self.roster.live())
        self.check_shards(now)
        cfg, c = self.run.cfg, self.counters
        live = sorted(self.roster.live(), key=self.roster.slot_of)
        ev = self.evaluator.finished()
        if ev is not None and ev.kind == "confirm":
            self.on_confirmed(ev)
        elif ev is not None:
            self.reporter.evaluated(ev)
            self.evaluator.keep_if_best(ev, self.reporter.eval_line(ev))
        self.maybe_confirm()
        self.evaluator.tick(live, c.env_steps, cfg.seed + EVAL_SEED_OFFSET + c.env_steps)
        self.reporter.periodic(now)
        self.run.checkpoint_if_due(now)
        if self.run.lock is not None:
            self.run.lock.refresh()

    def check_shards(self, now: float) -> None:
        """A learner shard that went silent or whose connection closed stops the run."""
        if self.shards is None:
            return
        if not self.shards.ready() and now - self.shards.said >= SHARDS_WAIT_SAY_S:
            self.shards.said = now  # workers are asked to wait meanwhile
            self.log(f"{self.shards.waiting()}: start them with a3c shard --connect ADDRESS "
                     "--index I (launch starts its own)")
        lost = self.shards.lost(now, self.run.cfg.run.heartbeat_timeout)
        if lost is not None and self.stop.reason is None:
            self.run.fault = (f"learner shard {lost.index} ({lost.host or '?'}, pid {lost.pid}, "
                              f"{lost.endpoint}) was lost: {lost.lost}")
            self.log(f"error: {self.run.fault}; the run stops (the newest complete checkpoint "
                     "stays; --resume continues it)")
            self.stop.request("shard_lost")

    def gather_shards(self, seconds: float) -> bool:
        """Ask every shard for its state and serve until all gave it (the final checkpoint);
        False if one did not within ``seconds``."""
        if self.shards is None:
            return True
        self.shards.collecting = False
        self.shards.request_collect()
        deadline = time.monotonic() + seconds
        while not self.shards.complete() and time.monotonic() < deadline:
            self.pump()
            self.check_shards(time.monotonic())
            if self.shards.lost(time.monotonic(), self.run.cfg.run.heartbeat_timeout):
                return False
        return self.shards.complete()

    def confirm(self, live: list[bytes]) -> None:
        """The training window reached the target: evaluate the current parameters as the
        final evaluation would (its episodes, seeds and policy), training going on meanwhile
        with the workers that hold no share."""
        cfg = self.run.cfg
        self.stop.confirming = True
        ev = self.evaluator.start("confirm", live, cfg.stop.eval_episodes,
                                  cfg.seed + EVAL_SEED_OFFSET, self.counters.env_steps,
                                  cfg.stop.eval_greedy)
        self.log(f"the training window reached the target ({self.stop.window():.2f} >= "
                 f"{self.stop.target:g}) at {ev.env_steps:,} env steps: confirming with an "
                 f"evaluation of {ev.total} episodes")

    def on_confirmed(self, ev: Evaluation) -> None:
        for identity in self.confirm_held:  # answered now (parameters, or at the end STOP)
            seq = self.waiting.pop(identity, None)
            if seq is not None:
                self.replies[identity] = seq
        self.confirm_held.clear()
        returns = ev.returns()
        passed = self.stop.confirmed(ev.env_steps, returns, ev.total, ev.version)
        mean = f"{sum(returns) / len(returns):.2f}" if returns else "none"
        if passed:
            self.confirmation = ev
            self.log(f"confirmed: the evaluation of {len(returns)} episodes is {mean} >= "
                     f"{self.stop.target:g}; stopping (this evaluation is the final one)")
        elif len(returns) < ev.total:
            self.log(f"confirmation incomplete ({len(returns)} of {ev.total} episodes: a "
                     "worker was lost); evaluating again")
        else:
            self.log(f"not confirmed: the evaluation of {len(returns)} episodes is {mean} < "
                     f"{self.stop.target:g}; training goes on")
        self.reporter.write_status()

    def evaluate_final(self, episodes: int) -> Evaluation:
        """Training is over: spread ``episodes`` of the final evaluation over the live workers
        and wait until each share is played or given up (the caller plays what is missing)."""
        self.final = True
        cfg = self.run.cfg
        self.evaluator.current = None  # a periodic one still running is superseded
        ev = self.evaluator.start("final", sorted(self.roster.live(), key=self.roster.slot_of),
                                  episodes,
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

    def stop_workers(self) -> None:
        """Queue a STOP for every known worker not told yet (zmq sends them while the learner
        finishes)."""
        for identity, entry in self.roster.entries():
            if self.roster.tell_stop(identity):
                self._send(identity, stop_message(self.run.run_id, self.stop.reason))
            if entry.fd is not None:
                self.monitor.closing.add(entry.fd)
        if self.shards is not None:
            self.shards.stop_all(self._send, self.run.run_id, self.stop.reason)

    def drain_with_stop(self, seconds: float) -> None:
        """Answer STOP to whatever arrives for ``seconds`` (a hello or payload in flight), or
        until the connection of every worker told to stop has closed."""
        reason = self.stop.reason or "stopped"
        while self.backlog:  # received before the stop, never handled
            self._send(self.backlog.popleft()[0][0].bytes, stop_message(self.run.run_id, reason))
        self.decoder.close()
        deadline = time.monotonic() + seconds
        poller = zmq.Poller()
        poller.register(self.sock, zmq.POLLIN)
        if self.monitor.socket is not None:
            poller.register(self.monitor.socket, zmq.POLLIN)
        while (remaining := deadline - time.monotonic()) > 0:
            self.monitor.watch()
            if self.monitor.settled():
                return
            ready = dict(poller.poll(max(1, int(remaining * 1000))))
            if self.sock not in ready:
                continue
            try:
                frames = recv(self.sock)
            except zmq.Again:
                continue
            self._send(frames[0].bytes, stop_message(self.run.run_id, reason))


class Decoder:
    """Decodes (and checks: the NaN scan, the norm) messages of OFF_THREAD_BYTES or more on a
    thread of its own; smaller ones are decoded when handled, where a thread's hand-off would
    cost more than it saves. numpy releases the interpreter lock for the scan, torch for the
    optimizer step, so the two overlap."""

    def __init__(self, max_bytes: int):
        self.max_bytes = max_bytes
        self.pool: ThreadPoolExecutor | None = None

    def submit(self, frames: list[zmq.Frame]) -> Callable[[], Message]:
        """The decoded message, when called (raises ProtocolError as ``decode`` does)."""
        if sum(len(f) for f in frames) < OFF_THREAD_BYTES:
            return partial(decode, frames, max_bytes=self.max_bytes)
        if self.pool is None:
            self.pool = ThreadPoolExecutor(1, thread_name_prefix="decode")
        return self.pool.submit(decode, frames, max_bytes=self.max_bytes).result

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True)
            self.pool = None


def stop_message(run_id: str, reason: str | None, seq: int = 0) -> Message:
    """The run is over: a worker told so exits."""
    return Message(STOP, run_id=run_id, seq=seq, body={"reason": reason or "stopped"})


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


def _peer_address(frames: list[zmq.Frame]) -> str | None:
    """The IP address the sender connected from (ZeroMQ's Peer-Address metadata)."""
    try:
        value = frames[-1].get("Peer-Address")
    except (zmq.ZMQError, AttributeError):
        return None
    return value if isinstance(value, str) and value else None


def make_server(run: LearnerRun, sock: zmq.Socket, endpoint: str, *, max_bytes: int,
                log: Callable[[str], None], max_workers: int = 1024,
                metrics: MetricsLogger | None = None, status_lines: bool = False
                ) -> LearnerServer:
    """The socket loop with its parts (roster, reporter) for one run on a bound socket."""
    roster = Roster(max_workers, log)
    evaluator = Evaluator(run.cfg, run.rule, log, save_best=run.save_best,
                          write_failed=run.write_failed)
    reporter = Reporter(run, roster, evaluator, metrics, endpoint=endpoint, log=log,
                        lines=status_lines)
    algo = algorithm(run.cfg.algo)
    return LearnerServer(sock, algo, run, roster, reporter, evaluator,
                         Trust(algo, run.cfg, run.rule.env), max_bytes=max_bytes, log=log)
