"""A sharded parameter server (``--learner-shards K``, DistBelief's and Gorila's answer to one
learner's ceiling): K learner processes, each owning a contiguous slice of the flat parameter
vector and its optimizer state, each on a ROUTER of its own.

The head (shard 0) is the learner as ever: the workers' handshake, counters, trust checks,
stop rules, evaluation, the run folder, status and summary, and slice 0. Shards 1 .. K-1
(``a3c shard``) connect to the head, are given the run's config, their slice and (on a resume)
its optimizer state, and then serve the workers' slices of each gradient: apply on arrival (or
batched, ``--apply-batch auto``), reply with their slice of the parameters. A worker clips its
whole gradient by its global norm first, sends each slice to its shard and assembles the
parameters from every reply (workers.shards).

Every ``STATE_S`` a shard tells the head its version, counters and its slice of the
parameters (so the head evaluates and checkpoints the whole model); when a checkpoint is due
the head asks for the optimizer state too, and writes one checkpoint of the whole vector once
every shard has answered: the same file a single learner writes, so a run can resume with any
number of shards. A shard that goes silent (or whose connection closes) is a learner fault: the
run stops without a final checkpoint (the newest complete one stays) and resumes as any run.
"""

from __future__ import annotations

import math
import os
import socket
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import zmq

from a3c.config.schema import ShardOptions
from a3c.config.settings import from_dict, nested
from a3c.errors import UserError
from a3c.nn.models import configure_torch
from a3c.runs.folder import await_learner
from a3c.wire.keys import client_keys, server_keys, start_authenticator
from a3c.wire.protocol import (
    GRADIENTS,
    HEARTBEAT,
    HELLO,
    PARAMS,
    SHARD,
    WELCOME,
    Message,
    ProtocolError,
    decode,
    error_message,
    require,
)
from a3c.wire.transport import (
    bind_router,
    connect_address,
    connect_dealer,
    recv,
    routing_id,
    send,
)
from envs import env_info
from learner.base import Outcome, Rule, rule_for, say
from learner.optim import join_states, slice_state

STATE_S = 0.25  # a shard's report to its head: version, counters, its parameters
JOIN_TIMEOUT_S = 120.0  # a shard gives up on a head that does not welcome it
OPT_PREFIX = "opt."  # tensors of optimizer state in a message: opt.<name>


def split_parts(numel: int, count: int) -> list[tuple[int, int]]:
    """``count`` contiguous slices of ``numel`` parameters, as equal as they come."""
    if count > numel:
        raise UserError(f"--learner-shards {count}: the model has only {numel} parameters")
    bounds = [numel * i // count for i in range(count + 1)]
    return list(zip(bounds[:-1], bounds[1:], strict=True))


def optimizer_tensors(state: dict[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """An optimizer state as message tensors (opt.<name>) and the rest (its body)."""
    tensors = {OPT_PREFIX + k: v.detach().cpu().numpy() for k, v in state.items()
               if isinstance(v, torch.Tensor)}
    rest = {k: v for k, v in state.items() if not isinstance(v, torch.Tensor)}
    return tensors, rest


def optimizer_state(msg: Message, rest: dict[str, Any], size: int) -> dict[str, Any] | None:
    """The optimizer state a message carries (None if it carries none)."""
    names = [k for k in msg.tensors if k.startswith(OPT_PREFIX)]
    if not names:
        return None
    require(msg, {**{k: (size,) for k in names},
                  **{k: msg.tensors[k].shape for k in msg.tensors if k not in names}})
    return {**rest, **{k[len(OPT_PREFIX):]: torch.from_numpy(np.array(msg.tensors[k]))
                       for k in names}}


@dataclass
class ShardEntry:
    """A shard as its head knows it."""

    index: int
    identity: bytes
    endpoint: str
    host: str
    pid: int
    fd: int | None
    last_seen: float
    version: int = 0
    applied: int = 0
    dropped: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    collected: tuple[int, dict[str, Any]] | None = None  # (collect id, optimizer slice)
    lost: str = ""  # why it is gone


class ShardSet:
    """The head's side: which shards joined, their slices, what they last said."""

    def __init__(self, count: int, rule: Rule, log: Callable[[str], None]):
        self.count = count
        self.rule = rule
        self.log = log
        self.parts = split_parts(rule.flat.numel, count)
        rule.own(*self.parts[0])
        self.members: dict[int, ShardEntry] = {}
        self.by_identity: dict[bytes, int] = {}
        self.collect_id = 0
        self.collecting = False
        self.said = time.monotonic()  # when the head last said it waits for its shards

    def ready(self) -> bool:
        return len(self.members) == self.count - 1

    def waiting(self) -> str:
        return f"waiting for the learner shards ({len(self.members)} of {self.count - 1} joined)"

    def endpoints(self) -> list[list[Any]]:
        """What a worker's welcome says: each shard's address and slice, in order."""
        return [[self.members[i].endpoint, *self.parts[i]] for i in sorted(self.members)]

    def on_message(self, identity: bytes, msg: Message, peer: tuple[str | None, int | None],
                   address: str | None, run: Any) -> Message:
        """A shard's join or state; the reply to send it."""
        op = msg.body.get("op")
        if op == "join":
            return self._join(identity, msg, peer, address, run)
        index = self.by_identity.get(identity)
        if index is None or op != "state":
            raise ProtocolError("unexpected", f"no shard joined as {identity!r}, or op {op!r}")
        entry = self.members[index]
        entry.last_seen = time.monotonic()
        lo, hi = self.parts[index]
        require(msg, {"params": (hi - lo,), **{k: (hi - lo,) for k in msg.tensors
                                                 if k.startswith(OPT_PREFIX)}})
        body = msg.body
        entry.version = int(body.get("version", 0))
        entry.applied = int(body.get("applied", 0))
        entry.dropped = int(body.get("dropped", 0))
        rejected = body.get("rejected", {})
        entry.rejected = {str(k): int(v) for k, v in rejected.items()} \
            if isinstance(rejected, dict) else {}
        with torch.no_grad():
            self.rule.flat.data[lo:hi].copy_(torch.from_numpy(np.asarray(msg.tensors["params"])))
        state = optimizer_state(msg, body.get("opt", {}) or {}, hi - lo)
        collect = body.get("collect", 0)
        if state is not None and collect == self.collect_id:
            entry.collected = (collect, state)
        return self.ack(run)

    def ack(self, run: Any) -> Message:
        return Message(SHARD, run_id=run.run_id, body={
            "op": "ack", "env_steps": run.counters.env_steps, "progress": run.progress(),
            "collect": self.collect_id if self.collecting else 0})

    def _join(self, identity: bytes, msg: Message, peer: tuple[str | None, int | None],
              address: str | None, run: Any) -> Message:
        body = msg.body
        index, endpoint = body.get("index"), body.get("endpoint")
        if not isinstance(index, int) or not 0 < index < self.count:
            raise ProtocolError("body", f"shard index {index!r}: this run has shards 1 .. "
                                        f"{self.count - 1}")
        if not isinstance(endpoint, str) or not endpoint.startswith(("tcp://", "ipc://")):
            raise ProtocolError("body", "a shard's join names its endpoint (tcp://HOST:PORT)")
        if index in self.members and not self.members[index].lost:
            raise ProtocolError("identity", f"shard {index} has joined already")
        if self.ready() or index in self.members:
            raise ProtocolError("unexpected", f"shard {index} joins a run already serving: a "
                                              "lost shard stops the run (resume it)")
        host = str(body.get("host", ""))
        advertise = body.get("advertise") or ""
        endpoint = connect_address(endpoint, str(advertise) or address)
        self.members[index] = ShardEntry(index, identity, endpoint, host,
                                         int(body.get("pid", 0) or 0), peer[1],
                                         time.monotonic())
        self.by_identity[identity] = index
        lo, hi = self.parts[index]
        tensors: dict[str, np.ndarray] = {"params": self.rule.flat.numpy()[lo:hi].copy()}
        rest: dict[str, Any] = {}
        version = self.rule.version
        loaded = self.rule.loaded
        if loaded is not None:  # a resumed run: this slice's optimizer state and version
            opt, rest = optimizer_tensors(slice_state(loaded["optimizer"], lo, hi))
            tensors.update(opt)
            for saved in loaded.get("shards", []):
                if saved.get("lo") == lo and saved.get("hi") == hi:
                    version = int(saved.get("version", version))
        self.members[index].version = version
        self.log(f"shard {index} joined from {host or '?'} (pid {body.get('pid')}), serving "
                 f"parameters {lo:,} .. {hi:,} at {endpoint}"
                 + ("" if not self.ready() else "; every shard has joined"))
        return Message(SHARD, run_id=run.run_id, version=version, body={
            "op": "welcome", "config": nested(run.cfg), "signature": run.signature,
            "index": index, "lo": lo, "hi": hi, "opt": rest,
            "env_steps": run.counters.env_steps, "progress": run.progress()}, tensors=tensors)

    def lost(self, now: float, timeout: float) -> ShardEntry | None:
        """The first shard silent for ``timeout`` seconds or disconnected, if any."""
        for entry in self.members.values():
            if not entry.lost and now - entry.last_seen > timeout:
                entry.lost = f"silent for {now - entry.last_seen:.1f}s"
            if entry.lost:
                return entry
        return None

    def disconnected(self, fd: int) -> None:
        for entry in self.members.values():
            if entry.fd == fd and not entry.lost:
                entry.lost = "its connection closed"

    def request_collect(self) -> None:
        """Ask every shard for its optimizer state (for a checkpoint)."""
        if not self.collecting:
            self.collect_id += 1
            self.collecting = True

    def complete(self) -> bool:
        """Every shard answered the newest collection."""
        return self.ready() and all(
            e.collected is not None and e.collected[0] == self.collect_id and not e.lost
            for e in self.members.values())

    def optimizer_state(self, head: dict[str, Any]) -> dict[str, Any]:
        """The whole vector's optimizer state: the head's slice and each shard's collected
        one, in order (call when complete())."""
        parts = [head]
        for i in range(1, self.count):
            collected = self.members[i].collected
            assert collected is not None
            parts.append(collected[1])
        self.collecting = False
        return join_states(parts)

    def describe(self) -> list[dict[str, Any]]:
        """Each slice, its version and counters (checkpoints and the summary keep them)."""
        out: list[dict[str, Any]] = [{"index": 0, "lo": self.parts[0][0],
                                      "hi": self.parts[0][1], "version": self.rule.version}]
        for i in range(1, self.count):
            lo, hi = self.parts[i]
            e = self.members.get(i)
            out.append({"index": i, "lo": lo, "hi": hi,
                        "version": e.version if e else None,
                        "applied": e.applied if e else 0, "dropped": e.dropped if e else 0,
                        "rejected": e.rejected if e else {},
                        "endpoint": e.endpoint if e else None, "lost": e.lost if e else ""})
        return out

    def stop_all(self, send: Callable[[bytes, Message], None], run_id: str,
                 reason: str | None) -> None:
        for entry in self.members.values():
            if not entry.lost:
                send(entry.identity, Message(SHARD, run_id=run_id,
                                             body={"op": "stop", "reason": reason or "stopped"}))


# --- the shard process -------------------------------------------------------------------


class Shard:
    """One shard's loop: the workers' gradient slices on ``sock``, its head on ``head``."""

    def __init__(self, opts: ShardOptions, sock: zmq.Socket, endpoint: str, head: zmq.Socket,
                 max_bytes: int):
        self.opts = opts
        self.sock = sock
        self.endpoint = endpoint
        self.head = head
        self.max_bytes = max_bytes
        self.rejected: Counter[str] = Counter()
        self.applied = 0
        self.dropped = 0
        self.waiting: dict[bytes, int] = {}
        self.replies: dict[bytes, int] = {}
        self.progress = 0.0
        self.collect = 0  # the collection the head asks for
        self.sent_collect = 0  # the last one answered
        self.last_head = time.monotonic()
        self.run_id = ""
        self.rule: Rule | None = None
        self.signature = ""

    def log(self, text: str) -> None:
        say(f"shard {self.opts.index}: {text}")

    def join(self) -> None:
        """Join the head: its welcome gives the run, the slice and its state."""
        deadline = time.monotonic() + JOIN_TIMEOUT_S
        hello = Message(SHARD, body={"op": "join", "index": self.opts.index,
                                     "endpoint": self.endpoint, "host": socket.gethostname(),
                                     "pid": os.getpid(), "advertise": self.opts.advertise})
        while True:
            send(self.head, hello)
            if self.head.poll(2000):
                reply = decode(recv(self.head)[0:], max_bytes=self.max_bytes)
                if reply.kind == SHARD and reply.body.get("op") == "welcome":
                    self._build(reply)
                    return
                if reply.kind == SHARD and reply.body.get("op") == "stop":
                    raise UserError("the head says the run is over")
                detail = reply.body.get("detail", reply.body)
                if reply.body.get("reason") not in ("busy",):
                    raise UserError(f"the head refused this shard: {detail}")
            if time.monotonic() > deadline:
                raise UserError(f"no head learner welcomed this shard at {self.opts.connect} "
                                f"within {JOIN_TIMEOUT_S:.0f}s")

    def _build(self, welcome: Message) -> None:
        body = welcome.body
        cfg = from_dict(body["config"])
        rule, self.signature = rule_for(cfg, env_info(cfg.env, cfg.env_kwargs))
        if self.signature != body.get("signature"):
            raise UserError(f"this shard builds model {self.signature} but the head has "
                            f"{body.get('signature')}: are both running the same version?")
        lo, hi = int(body["lo"]), int(body["hi"])
        rule.own(lo, hi)
        require(welcome, {"params": (hi - lo,), **{k: (hi - lo,) for k in welcome.tensors
                                                   if k.startswith(OPT_PREFIX)}})
        with torch.no_grad():
            rule.flat.data[lo:hi].copy_(torch.from_numpy(np.array(welcome.tensors["params"])))
        state = optimizer_state(welcome, body.get("opt", {}) or {}, hi - lo)
        if state is not None:
            rule.optimizer.load_state_dict(state)
        rule.version = welcome.version
        self.rule = rule
        self.run_id = welcome.run_id
        self.progress = float(body.get("progress", 0.0))
        self.log(f"joined run {self.run_id}: parameters {lo:,} .. {hi:,} of "
                 f"{rule.flat.numel:,} at version {rule.version}, serving on {self.endpoint}")

    def serve(self) -> int:
        """Serve until the head says stop (0) or is lost (1)."""
        assert self.rule is not None
        cfg = self.rule.cfg
        poller = zmq.Poller()
        poller.register(self.sock, zmq.POLLIN)
        poller.register(self.head, zmq.POLLIN)
        last_state = 0.0
        while True:
            ready = dict(poller.poll(50))
            if self.sock in ready:
                for _ in range(256):
                    try:
                        frames = recv(self.sock)
                    except zmq.Again:
                        break
                    self.handle(frames)
                self.book(self.rule.flush(self.progress))
                self.flush_replies()
            if self.head in ready:
                while True:
                    try:
                        frames = recv(self.head)
                    except zmq.Again:
                        break
                    stop = self.on_head(frames)
                    if stop is not None:
                        self.log(f"the head says stop ({stop})")
                        return 0
            now = time.monotonic()
            if now - last_state >= STATE_S:
                last_state = now
                self.report()
            if now - self.last_head > cfg.run.heartbeat_timeout:
                self.log(f"error: the head learner at {self.opts.connect} has been silent for "
                         f"{now - self.last_head:.0f}s; this shard stops")
                return 1

    def handle(self, frames: list[zmq.Frame]) -> None:
        """A worker's message: validated, then its gradient slice applied (never raises on
        bad input: an error reply and a counter)."""
        assert self.rule is not None
        identity = frames[0].bytes
        try:
            msg = decode(frames[1:], max_bytes=self.max_bytes)
            if msg.run_id != self.run_id:
                raise ProtocolError("run_id", f"run {msg.run_id!r} is not this shard's "
                                              f"{self.run_id}")
            if msg.kind == HELLO:
                sig = msg.body.get("signature", "")
                if sig and sig != self.signature:
                    raise ProtocolError("signature", f"model signature {sig} differs from "
                                                     f"the shard's {self.signature}")
                lo, hi = self.rule.part
                send(self.sock, Message(WELCOME, run_id=self.run_id, seq=msg.seq,
                                        version=self.rule.version, body={"part": [lo, hi]},
                                        tensors={"params": self.rule.owned()}),
                     identity, copy=True)
            elif msg.kind == GRADIENTS:
                self.rule.check(msg)
                self.waiting[identity] = msg.seq
                self.book(self.rule.submit(identity, msg, self.progress, set()))
            elif msg.kind != HEARTBEAT:
                raise ProtocolError("unexpected", f"a shard does not accept {msg.kind!r}")
        except ProtocolError as err:
            self.rejected[err.reason] += 1
            if sum(self.rejected.values()) <= 20:
                self.log(f"rejected a message: {err}")
            try:
                send(self.sock, error_message(err.reason, err.detail, run_id=self.run_id),
                     identity)
            except zmq.ZMQError:
                pass

    def book(self, outcome: Outcome) -> None:
        self.applied += outcome.applied
        self.dropped += outcome.dropped
        for identity in outcome.release:
            seq = self.waiting.pop(identity, None)
            if seq is not None:
                self.replies[identity] = seq

    def flush_replies(self) -> None:
        if not self.replies:
            return
        assert self.rule is not None
        snapshot = self.rule.owned().copy()  # one copy for every reply of this flush
        for identity, seq in self.replies.items():
            try:
                send(self.sock, Message(PARAMS, run_id=self.run_id, seq=seq,
                                        version=self.rule.version,
                                        tensors={"params": snapshot}), identity)
            except zmq.ZMQError:
                self.rejected["unroutable"] += 1
        self.replies.clear()

    def on_head(self, frames: list[zmq.Frame]) -> str | None:
        """The head's ack (progress, a collection asked for) or stop (its reason)."""
        try:
            msg = decode(frames, max_bytes=self.max_bytes)
        except ProtocolError as err:
            self.log(f"rejected a message from the head: {err}")
            return None
        self.last_head = time.monotonic()
        op = msg.body.get("op")
        if msg.kind == SHARD and op == "stop":
            return str(msg.body.get("reason", "stopped"))
        if msg.kind == SHARD and op == "ack":
            progress = msg.body.get("progress")
            if isinstance(progress, (int, float)) and math.isfinite(progress):
                self.progress = float(progress)
            collect = msg.body.get("collect", 0)
            if isinstance(collect, int) and collect > self.sent_collect:
                self.collect = collect
        elif msg.kind == "error":
            self.log(f"the head refused our report: {msg.body.get('detail', msg.body)}")
        return None

    def report(self) -> None:
        """Version, counters and this slice's parameters to the head (and the optimizer state
        when it asked for it)."""
        assert self.rule is not None
        body: dict[str, Any] = {"op": "state", "version": self.rule.version,
                                "applied": self.applied, "dropped": self.dropped,
                                "rejected": dict(self.rejected)}
        tensors = {"params": self.rule.owned().copy()}
        if self.collect > self.sent_collect:
            opt, rest = optimizer_tensors(self.rule.optimizer.state_dict())
            tensors.update({k: v.copy() for k, v in opt.items()})
            body.update(collect=self.collect, opt=rest)
            self.sent_collect = self.collect
        try:
            send(self.head, Message(SHARD, run_id=self.run_id, version=self.rule.version,
                                    body=body, tensors=tensors))
        except zmq.Again:
            pass  # the head is gone or swamped: its silence is judged in serve()


def run_shard(opts: ShardOptions) -> int:
    """One shard process: join the head, serve until it says stop."""
    configure_torch()
    address = opts.connect
    if opts.join:
        address, _ = await_learner(opts.join, JOIN_TIMEOUT_S,
                                   lambda text: say(f"shard {opts.index}: {text}"))
    max_bytes = int(opts.max_message_mb * (1 << 20))
    keys = server_keys(opts.keys) if opts.keys else None
    ctx = zmq.Context()
    auth = start_authenticator(ctx, keys) if keys is not None else None
    head = None
    sock = None
    try:
        sock, endpoint = bind_router(ctx, opts.bind, max_bytes=max_bytes, curve=keys)
        curve = (client_keys(opts.keys, opts.key_name or f"worker-{opts.index}")
                 if opts.keys else None)
        head = connect_dealer(ctx, address, routing_id(f"shard-{opts.index}"),
                              max_bytes=max_bytes, curve=curve)
        shard = Shard(opts, sock, endpoint, head, max_bytes)
        shard.join()
        return shard.serve()
    finally:
        for s in (sock, head):
            if s is not None:
                s.close(0)
        if auth is not None:
            auth.stop()
        ctx.term()
