"""The learner's socket loop: polling, handshakes, liveness, dispatch, stop rules, reporting.

No learning math lives here: the update rule gets validated arrays and returns what it did.
Every message is decoded and validated before anything else; a bad one gets an error reply
and a counter, and never reaches the rule.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import time
import traceback
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zmq

from a3c.config import TrainConfig
from a3c.metrics import COLUMNS, REJECT_COUNTERS, MetricsLogger
from a3c.protocol import (
    ERROR,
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
    parse_stats,
)
from a3c.runs import RunDir, write_json
from a3c.transport import recv, send
from learner.base import Outcome, Rule

DRAIN_LIMIT = 256  # messages handled per poll before replies are flushed
PERIODIC_S = 0.25


@dataclass
class WorkerEntry:
    """What the learner knows about one live worker."""

    name: str
    slot: int
    host: str
    pid: int
    last_seen: float
    joined: float
    version: int = 0
    steps: int = 0
    episodes: int = 0
    sps: float = 0.0
    last_return: float | None = None
    updates: int = 0
    state: str = "joined"


@dataclass
class Counters:
    """Run counters; checkpointed so a resumed run continues them."""

    env_steps: int = 0
    updates: int = 0
    episodes: int = 0
    dropped_stale: int = 0
    sync_missed: int = 0
    train_wall_s: float = 0.0
    rejected: Counter[str] = field(default_factory=Counter)  # by reason

    def state_dict(self) -> dict[str, Any]:
        return {"env_steps": self.env_steps, "updates": self.updates, "episodes": self.episodes,
                "dropped_stale": self.dropped_stale, "sync_missed": self.sync_missed,
                "train_wall_s": self.train_wall_s, "rejected": dict(self.rejected)}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Counters:
        return cls(env_steps=int(state["env_steps"]), updates=int(state["updates"]),
                   episodes=int(state["episodes"]), dropped_stale=int(state["dropped_stale"]),
                   sync_missed=int(state.get("sync_missed", 0)),
                   train_wall_s=float(state["train_wall_s"]),
                   rejected=Counter({str(k): int(v) for k, v in state["rejected"].items()}))


@dataclass
class Interval:
    """Sums over one metrics interval."""

    start: float
    steps0: int
    updates0: int
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    losses: dict[str, list[float]] = field(default_factory=dict)
    staleness: list[int] = field(default_factory=list)
    bytes_in: int = 0
    bytes_out: int = 0
    wait_s: float = 0.0
    worker_s: float = 0.0


class LearnerServer:
    """Serves one run on a bound ROUTER until a stop rule fires or ``request_stop``."""

    def __init__(self, *, cfg: TrainConfig, sock: zmq.Socket, rule: Rule, run: RunDir,
                 metrics: MetricsLogger | None, run_id: str, signature: str,
                 target: float | None, endpoint: str, max_bytes: int,
                 counters: Counters | None = None, max_workers: int = 1024,
                 log: Any = None):
        self.cfg = cfg
        self.sock = sock
        self.rule = rule
        self.run = run
        self.metrics = metrics
        self.run_id = run_id
        self.signature = signature
        self.target = target
        self.endpoint = endpoint
        self.max_bytes = max_bytes
        self.counters = counters or Counters()
        self.max_workers = max_workers
        self.rejected = self.counters.rejected
        self.log = log or (lambda text: print(f"learner: {text}", flush=True))
        self.workers: dict[bytes, WorkerEntry] = {}
        self.next_slot = 0
        self.recent: deque[float] = deque(maxlen=cfg.target_window)
        self.stop_reason: str | None = None
        self.waiting: dict[bytes, int] = {}  # worker -> seq of its unanswered payload
        self.replies: dict[bytes, int] = {}  # answers due at the next flush
        self.start = time.monotonic()
        self.wall0 = self.counters.train_wall_s
        self.interval = Interval(self.start, self.counters.env_steps, self.counters.updates)
        self.last_periodic = 0.0
        self.last_metrics = self.start
        self.last_status = 0.0
        self.last_checkpoint = self.start
        self.last_checkpoint_updates = self.counters.updates
        self.checkpoint_hook: Any = None  # called every --checkpoint-every seconds
        self.on_periodic: Any = None  # called a few times a second (status lines)
        self.state = "training"
        self.last_rates = (0.0, 0.0)

    # ---- the loop -------------------------------------------------------------------------

    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason

    def wall_s(self) -> float:
        return self.wall0 + time.monotonic() - self.start

    def serve(self) -> str:
        """Run until stopped; returns the stop reason."""
        self.log(f"run {self.run_id} listening on {self.endpoint}")
        while self.stop_reason is None:
            if self.sock.poll(50, zmq.POLLIN):
                for _ in range(DRAIN_LIMIT):
                    try:
                        frames = recv(self.sock)
                    except zmq.Again:
                        break
                    self.handle(frames)
                    if self.stop_reason is not None:
                        break
                self.flush_replies()
            now = time.monotonic()
            if now - self.last_periodic >= PERIODIC_S:
                self.periodic(now)
        self.counters.train_wall_s = self.wall_s()
        return self.stop_reason

    def handle(self, frames: list[zmq.Frame]) -> None:
        """Decode, validate and dispatch one message; never raises on bad input."""
        identity = frames[0].bytes
        try:
            msg = decode(frames[1:], max_bytes=self.max_bytes)
            self.interval.bytes_in += msg.nbytes
            self.dispatch(identity, msg)
        except ProtocolError as e:
            self.reject(identity, e, frames)
        except Exception:  # a bug, not bad input: report it and keep serving
            self.rejected["internal"] += 1
            self.log("internal error handling a message:\n" + traceback.format_exc())

    def reject(self, identity: bytes, err: ProtocolError, frames: list[zmq.Frame]) -> None:
        self.rejected[err.reason] += 1
        if sum(self.rejected.values()) <= 20 or err.reason in ("signature", "version"):
            self.log(f"rejected a message from {identity[:40]!r}: {err}")
        self._send(identity, error_message(err.reason, err.detail, run_id=self.run_id))

    def dispatch(self, identity: bytes, msg: Message) -> None:
        if msg.kind == HELLO:
            self.on_hello(identity, msg)
            return
        entry = self.known(identity, msg)
        if msg.kind == self.rule.payload:
            self.on_payload(identity, entry, msg)
        elif msg.kind == HEARTBEAT:
            entry.last_seen = time.monotonic()
        elif msg.kind == STATS:
            self.record(entry, parse_stats(msg.body))
        elif msg.kind == ERROR:
            self.log(f"worker {entry.name} reports: {msg.body.get('detail', msg.body)}")
        else:
            raise ProtocolError("unexpected", f"a learner does not accept {msg.kind!r}")

    def known(self, identity: bytes, msg: Message) -> WorkerEntry:
        """The entry of the worker sending a payload of this run.

        A worker this process has not welcomed but that carries this run's id was welcomed
        before: by this learner before it forgot the worker (missed heartbeats), or by this
        run's learner before a restart from checkpoint. It is taken back as it is, and its
        payload judged by the normal staleness rules.
        """
        if not msg.run_id:
            raise ProtocolError("unknown_worker", "say hello first")
        if msg.run_id != self.run_id:
            raise ProtocolError("run_id", f"run {msg.run_id!r} is not this run ({self.run_id})")
        entry = self.workers.get(identity)
        if entry is None:
            entry = self.register(identity, host="", pid=0, verb="rejoined")
        entry.last_seen = time.monotonic()
        return entry

    def register(self, identity: bytes, *, host: str, pid: int, verb: str) -> WorkerEntry:
        if len(self.workers) >= self.max_workers:
            raise ProtocolError("full", f"{self.max_workers} workers already known")
        now = time.monotonic()
        entry = WorkerEntry(name=identity.decode(errors="replace")[:80], slot=self.next_slot,
                            host=host[:100], pid=pid, last_seen=now, joined=now)
        self.next_slot += 1
        self.workers[identity] = entry
        self.log(f"worker {entry.name} {verb} (slot {entry.slot}, {len(self.workers)} live)")
        return entry

    # ---- handlers -------------------------------------------------------------------------

    def on_hello(self, identity: bytes, msg: Message) -> None:
        body = msg.body
        sig = body.get("signature", "")
        host, pid = body.get("host", ""), body.get("pid", 0)
        if not isinstance(sig, str) or not isinstance(host, str) or not isinstance(pid, int):
            raise ProtocolError("body", "hello needs host (str), pid (int), signature (str)")
        if sig and sig != self.signature:
            raise ProtocolError("signature", f"model signature {sig} differs from the "
                                             f"learner's {self.signature}")
        if msg.tensors:
            raise ProtocolError("shape", "hello carries no tensors")
        if self.stop_reason is not None:
            self._send(identity, Message(STOP, run_id=self.run_id, seq=msg.seq,
                                         body={"reason": self.stop_reason}))
            return
        entry = self.workers.get(identity)
        if entry is None:
            entry = self.register(identity, host=host, pid=pid, verb="joined")
        entry.last_seen = time.monotonic()
        entry.version = self.rule.version
        body = {"config": dataclasses.asdict(self.cfg), "signature": self.signature,
                "slot": entry.slot}
        self._send(identity, Message(WELCOME, run_id=self.run_id, seq=msg.seq,
                                     version=self.rule.version, body=body,
                                     tensors={"params": self.rule.params()}), copy=True)

    def on_payload(self, identity: bytes, entry: WorkerEntry, msg: Message) -> None:
        """Gradients, a rollout or transitions: validated in full, then given to the rule."""
        self.rule.check(msg)
        stats = parse_stats(msg.body)
        self.record(entry, stats)
        for k, v in stats.losses.items():
            self.interval.losses.setdefault(k, []).append(v)
        entry.state = "training"
        self.waiting[identity] = msg.seq
        self.apply(self.rule.submit(identity, msg, self.progress(), set(self.workers)))

    def progress(self) -> float:
        return self.counters.env_steps / self.cfg.total_steps

    def apply(self, outcome: Outcome) -> None:
        """Count what the rule did, queue replies to the workers it released."""
        self.counters.updates += outcome.updates
        self.counters.dropped_stale += outcome.dropped
        self.counters.sync_missed += outcome.missed
        self.interval.staleness.extend(outcome.staleness)
        for k, v in outcome.stats.items():
            self.interval.losses.setdefault(k, []).append(v)
        for identity, n in outcome.per_worker.items():
            entry = self.workers.get(identity)
            if entry is not None:
                entry.updates += n
        for identity in outcome.release:
            seq = self.waiting.pop(identity, None)
            if seq is not None:
                self.replies[identity] = seq
        every = self.cfg.checkpoint_every_updates
        if every and self.checkpoint_hook is not None and self.counters.updates >= (
                self.last_checkpoint_updates + every):
            self.save_checkpoint()
        if outcome.updates or outcome.release:
            self.check_stop_rules()

    def record(self, entry: WorkerEntry, stats: Stats) -> None:
        """Count a worker's env steps and finished episodes."""
        self.counters.env_steps += stats.steps
        entry.steps += stats.steps
        entry.sps = stats.sps
        self.interval.wait_s += stats.wait_s
        for ret, length in stats.episodes:
            self.counters.episodes += 1
            entry.episodes += 1
            entry.last_return = ret
            self.recent.append(ret)
            self.interval.returns.append(ret)
            self.interval.lengths.append(length)
            if self.metrics is not None:
                self.metrics.episode(ret, length, self.counters.env_steps)

    def flush_replies(self) -> None:
        """Answer every released worker: the newest parameters if its copy is older, else an
        acknowledgement carrying the version (and the run's env steps, for schedules)."""
        if not self.replies:
            return
        version = self.rule.version
        snapshot: np.ndarray | None = None
        body = {"env_steps": self.counters.env_steps}
        for identity, seq in self.replies.items():
            entry = self.workers.get(identity)
            tensors = {}
            if entry is None or entry.version < version:
                if snapshot is None:  # one copy, shared by every reply of this flush
                    snapshot = np.frombuffer(self.rule.params().tobytes(), dtype=np.float32)
                tensors = {"params": snapshot}
            if entry is not None:
                entry.version = version
            self._send(identity, Message(PARAMS, run_id=self.run_id, seq=seq, version=version,
                                         body=body, tensors=tensors))
        self.replies.clear()

    def _send(self, identity: bytes, msg: Message, copy: bool = False) -> None:
        try:
            self.interval.bytes_out += send(self.sock, msg, identity, copy=copy,
                                            wire_dtype=self.cfg.wire_dtype)
        except zmq.ZMQError:
            self.rejected["unroutable"] += 1  # the peer is gone or its queue is full

    # ---- stop rules, liveness, reporting --------------------------------------------------

    def return_window(self) -> float | None:
        if len(self.recent) < self.cfg.target_window:
            return None
        return sum(self.recent) / len(self.recent)

    def check_stop_rules(self) -> None:
        mean = self.return_window()
        if self.target is not None and mean is not None and mean >= self.target:
            self.request_stop("target")
        elif self.counters.env_steps >= self.cfg.total_steps:
            self.request_stop("total_steps")
        elif self.cfg.time_limit and self.wall_s() >= self.cfg.time_limit:
            self.request_stop("time_limit")

    def periodic(self, now: float) -> None:
        self.last_periodic = now
        self.apply(self.rule.tick(now, set(self.workers), self.progress()))
        self.flush_replies()
        self.check_stop_rules()
        for identity, entry in list(self.workers.items()):
            # a worker held at a synchronous step is waiting for us, not silent
            if identity not in self.waiting and now - entry.last_seen > self.cfg.heartbeat_timeout:
                del self.workers[identity]
                self.log(f"forgot worker {entry.name} (silent for "
                         f"{now - entry.last_seen:.1f}s; {len(self.workers)} live)")
        if now - self.last_metrics >= self.cfg.log_every:
            self.write_metrics(now)
        if now - self.last_status >= 0.5:
            self.write_status()
        due = now - self.last_checkpoint >= self.cfg.checkpoint_every
        if self.checkpoint_hook is not None and due:
            self.save_checkpoint()
        if self.on_periodic is not None:
            self.on_periodic()

    def save_checkpoint(self) -> None:
        self.last_checkpoint = time.monotonic()
        self.last_checkpoint_updates = self.counters.updates
        self.checkpoint_hook()

    def write_metrics(self, now: float) -> None:
        iv = self.interval
        dt = max(now - iv.start, 1e-9)
        steps = self.counters.env_steps - iv.steps0
        updates = self.counters.updates - iv.updates0
        sps, ups = steps / dt, updates / dt
        self.last_rates = (sps, ups)
        live = len(self.workers)
        values = {
            "charts/episodic_return": _mean(iv.returns),
            "charts/episodic_length": _mean(iv.lengths),
            "charts/return_window": self.return_window(),
            "charts/episodes": float(self.counters.episodes),
            "charts/SPS": sps,
            "charts/updates_per_s": ups,
            "charts/learning_rate": self.rule.learning_rate(
                self.counters.env_steps / self.cfg.total_steps),
            "transport/staleness": _mean(iv.staleness),
            "transport/dropped_stale": float(self.counters.dropped_stale),
            "transport/sync_missed": float(self.counters.sync_missed),
            "transport/rejected": float(sum(self.rejected.values())),
            **{f"transport/rejected_{r}": float(self.rejected[r]) for r in REJECT_COUNTERS},

            "transport/live_workers": float(live),
            "transport/bytes_in_per_s": iv.bytes_in / dt,
            "transport/bytes_out_per_s": iv.bytes_out / dt,
            "transport/bytes_per_update": (iv.bytes_in + iv.bytes_out) / updates if updates
            else None,
            "transport/worker_wait_frac": iv.wait_s / (dt * live) if live else None,
        }
        for k, v in iv.losses.items():
            if f"losses/{k}" in COLUMNS:
                values[f"losses/{k}"] = _mean(v)
        if self.metrics is not None:
            self.metrics.row(self.wall_s(), self.counters.env_steps, self.counters.updates,
                             values)
        self.last_metrics = now
        self.interval = Interval(now, self.counters.env_steps, self.counters.updates)

    def status(self) -> dict[str, Any]:
        """The learner's live state as a JSON-able dict (status.json, the launcher's table)."""
        now = time.monotonic()
        mean = self.return_window()
        return {
            "run_id": self.run_id, "state": self.state, "endpoint": self.endpoint,
            "pid": os.getpid(), "host": socket.gethostname(),
            "algo": self.cfg.algo, "env": self.cfg.env,
            "wall_s": round(self.wall_s(), 3), "env_steps": self.counters.env_steps,
            "updates": self.counters.updates, "version": self.rule.version,
            "episodes": self.counters.episodes,
            "sps": round(self.last_rates[0], 1), "updates_per_s": round(self.last_rates[1], 2),
            "return_window": mean, "target": self.target, "target_window": self.cfg.target_window,
            "total_steps": self.cfg.total_steps, "time_limit": self.cfg.time_limit,
            "staleness": _mean(self.interval.staleness),
            "dropped_stale": self.counters.dropped_stale,
            "rejected": dict(self.rejected), "stop_reason": self.stop_reason,
            "workers": [
                {"name": e.name, "slot": e.slot, "state": e.state, "steps": e.steps,
                 "updates": e.updates,
                 "sps": round(e.sps, 1), "episodes": e.episodes, "last_return": e.last_return,
                 "version_lag": self.rule.version - e.version,
                 "seen_s_ago": round(now - e.last_seen, 2)}
                for e in sorted(self.workers.values(), key=lambda e: e.slot)],
        }

    def write_status(self) -> None:
        self.last_status = time.monotonic()
        try:
            write_json(self.run.status, self.status(), durable=False)
        except OSError as e:
            self.log(f"cannot write {self.run.status}: {e}")

    def stop_workers(self) -> None:
        """Queue a STOP for every known worker (zmq sends them while the learner finishes)."""
        reason = self.stop_reason or "stopped"
        for identity, entry in self.workers.items():
            self._send(identity, Message(STOP, run_id=self.run_id, body={"reason": reason}))
            entry.state = "stopped"

    def drain_with_stop(self, seconds: float) -> None:
        """Answer STOP to whatever arrives for ``seconds`` (a hello or payload in flight)."""
        reason = self.stop_reason or "stopped"
        deadline = time.monotonic() + seconds
        while (remaining := deadline - time.monotonic()) > 0:
            if not self.sock.poll(max(1, int(remaining * 1000)), zmq.POLLIN):
                continue
            try:
                frames = recv(self.sock)
            except zmq.Again:
                continue
            self._send(frames[0].bytes, Message(STOP, run_id=self.run_id,
                                                body={"reason": reason}))


def _mean(xs: list[float] | list[int]) -> float | None:
    return sum(xs) / len(xs) if xs else None
