"""The learner's roster of workers: who is live, their slots, what each has done.

Entries are keyed by routing id (``NAME~token``, a3c.wire.transport.routing_id) and shown by name.
A name is one worker: a second live connection claiming it is refused (``identity``), unless,
under CURVE, it holds the same key (the same worker reconnecting), and each name is bound to
the first key it was seen with, so another allowlisted key cannot speak for it. A worker's
connection closing (the socket monitor's disconnect, by file descriptor) forgets it at once.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Container, Iterator
from dataclasses import dataclass, field
from typing import Any

from a3c.wire.protocol import ProtocolError, Stats
from a3c.wire.transport import name_of
from learner.trust import Backing


@dataclass
class WorkerEntry:
    """What the learner knows about one live worker."""

    name: str
    slot: int
    host: str
    pid: int
    last_seen: float
    joined: float
    version: int = 0  # the parameter version its copy holds
    steps: int = 0
    episodes: int = 0
    sps: float = 0.0
    last_return: float | None = None
    updates: int = 0
    state: str = "joined"
    backing: Backing = field(default_factory=Backing)  # what its episodes may claim
    user_id: str | None = None  # its CURVE public key (ZAP User-Id); None without CURVE
    fd: int | None = None  # the socket its messages arrive on (for disconnect events)
    slow_s: float | None = None  # state "slow": how long its current env step has taken
    rejected_since: float | None = None  # its messages rejected since then, none accepted
    last_rejection: str = ""


JOIN_LINES = 30  # join, reconnect and leave lines logged per minute


class Roster:
    """Live workers by routing id. A slot is handed out once per name and kept by it."""

    def __init__(self, max_workers: int, log: Callable[[str], None]):
        self.max_workers = max_workers
        self.log = log
        self.workers: dict[bytes, WorkerEntry] = {}
        self.next_slot = 0
        self.slots: dict[str, int] = {}  # a name keeps its slot (and seeds) when it returns
        self.keys: dict[str, str] = {}  # name -> the CURVE key it first came with
        self.window_start, self.lines, self.held = time.monotonic(), 0, 0

    def __len__(self) -> int:
        return len(self.workers)

    def __iter__(self) -> Iterator[bytes]:
        return iter(self.workers)

    def get(self, identity: bytes) -> WorkerEntry | None:
        return self.workers.get(identity)

    def live(self) -> set[bytes]:
        return set(self.workers)

    def entries(self) -> list[tuple[bytes, WorkerEntry]]:
        return list(self.workers.items())

    def slot_of(self, identity: bytes) -> int:
        """A worker's slot (after every slot for one this roster does not know)."""
        entry = self.workers.get(identity)
        return entry.slot if entry is not None else self.max_workers

    def known(self, identity: bytes, run_id: str, own_run: str,
              peer: tuple[str | None, int | None]) -> WorkerEntry:
        """The entry of the worker sending a message of run ``run_id`` (peer: its CURVE key
        and connection).

        A worker this process has not welcomed but that carries this run's id was welcomed
        before: by this learner before it forgot the worker (missed heartbeats), or by this
        run's learner before a restart from checkpoint. It is taken back as it is, and its
        payload judged by the normal staleness rules.
        """
        if not run_id:
            raise ProtocolError("unknown_worker", "say hello first")
        if run_id != own_run:
            raise ProtocolError("run_id", f"run {run_id!r} is not this run ({own_run})")
        user_id, fd = peer
        return self.admit(identity, verb="rejoined", user_id=user_id, fd=fd)

    def tell_stop(self, identity: bytes) -> bool:
        """Whether a STOP is still owed to this worker (each is told once; it exits when
        told); it counts as told from now on."""
        entry = self.workers.get(identity)
        if entry is not None and entry.state == "stopped":
            return False
        if entry is not None:
            entry.state = "stopped"
        return True

    def admit(self, identity: bytes, *, host: str = "", pid: int = 0, verb: str = "joined",
              user_id: str | None = None, fd: int | None = None) -> WorkerEntry:
        """The entry of ``identity``, registering it if new; marks it seen now. ProtocolError
        'full' at --max-workers, 'identity' for a name that is live on another connection
        or bound to another key. A hello names the process behind the identity."""
        entry = self.workers.get(identity)
        if entry is not None and entry.user_id != user_id:
            raise ProtocolError("identity", "this connection's key is not the one it joined "
                                            "with")
        if entry is None:
            entry = self._register(identity, verb, user_id)
        if pid and (pid, host[:100]) != (entry.pid, entry.host):
            if entry.pid:
                self.log(f"worker {entry.name} is now process {pid} on {host[:100]}")
            entry.pid, entry.host = pid, host[:100]
        if fd is not None:
            entry.fd = fd
        entry.last_seen = time.monotonic()
        return entry

    def _register(self, identity: bytes, verb: str, user_id: str | None) -> WorkerEntry:
        name = name_of(identity)
        bound = self.keys.get(name)
        if bound is not None and bound != user_id:
            raise ProtocolError("identity", f"the name {name} belongs to another key")
        live = next(((i, e) for i, e in self.workers.items() if e.name == name), None)
        if live is not None:
            if user_id is None:
                raise ProtocolError("identity", f"a live worker already uses the name {name}")
            old, entry = live  # the same key: the same worker, on a new connection
            del self.workers[old]
            self.workers[identity] = entry
            self.limited(f"worker {name} reconnected")
            return entry
        if len(self.workers) >= self.max_workers:
            raise ProtocolError("full", f"{self.max_workers} workers already known")
        now = time.monotonic()
        if name not in self.slots:
            self.slots[name] = self.next_slot
            self.next_slot += 1
        if user_id is not None:
            self.keys[name] = user_id
        entry = WorkerEntry(name=name, slot=self.slots[name], host="", pid=0, last_seen=now,
                            joined=now, user_id=user_id)
        self.workers[identity] = entry
        self.limited(f"worker {name} {verb} (slot {entry.slot}, {len(self.workers)} live)")
        return entry

    def limited(self, text: str) -> None:
        """A join line, at most JOIN_LINES a minute (a flood of hellos is not a flood of
        lines); the lines held back are counted in the next one."""
        now = time.monotonic()
        if now - self.window_start >= 60.0:
            self.window_start, self.lines, held = now, 0, self.held
            self.held = 0
            if held:
                self.log(f"({held} more join lines in the last minute were not logged)")
        if self.lines < JOIN_LINES:
            self.lines += 1
            self.log(text)
        else:
            self.held += 1

    def disconnected(self, fd: int) -> list[bytes]:
        """The connection on ``fd`` closed: forget its workers now; their identities. (A
        worker told to stop stays in the roster's last rows, as stopped.)"""
        gone = [i for i, e in self.workers.items() if e.fd == fd and e.state != "stopped"]
        for identity in gone:
            entry = self.workers.pop(identity)
            self.limited(f"worker {entry.name} disconnected ({len(self.workers)} live)")
        return gone

    def rejected(self, identity: bytes, why: str) -> None:
        """A message of this worker was rejected (its next accepted payload clears it)."""
        entry = self.workers.get(identity)
        if entry is not None:
            if entry.rejected_since is None:
                entry.rejected_since = time.monotonic()
            entry.last_rejection = why

    def all_rejected(self, now: float, patience: float) -> WorkerEntry | None:
        """A live worker none of whose messages was accepted for ``patience`` seconds while
        they were being rejected."""
        return next((e for e in self.workers.values() if e.rejected_since is not None
                     and now - e.rejected_since >= patience), None)

    def slow(self, entry: WorkerEntry, slow_s: Any) -> None:
        """A heartbeat saying the worker's env step has taken ``slow_s`` seconds so far."""
        if not isinstance(slow_s, int | float) or not 0 <= slow_s < 1e9 \
                or entry.state == "stopped":
            return
        if entry.state != "slow":
            self.log(f"worker {entry.name} is slow: one env step has taken {slow_s:.1f}s "
                     f"so far")
        entry.state, entry.slow_s = "slow", float(slow_s)

    def record(self, entry: WorkerEntry, stats: Stats) -> None:
        """A worker's own counters from its report."""
        entry.slow_s = None
        entry.steps += stats.steps
        entry.sps = stats.sps
        entry.episodes += len(stats.episodes)
        if stats.episodes:
            entry.last_return = stats.episodes[-1][0]

    def credit(self, per_worker: dict[bytes, int]) -> None:
        """Updates a rule credited to each worker."""
        for identity, n in per_worker.items():
            entry = self.workers.get(identity)
            if entry is not None:
                entry.updates += n

    def forget_silent(self, now: float, timeout: float, held: Container[bytes]) -> None:
        """Forget workers silent for ``timeout`` seconds, except those ``held`` at a
        synchronous step (they wait for us, they are not silent)."""
        for identity, entry in list(self.workers.items()):
            if identity not in held and now - entry.last_seen > timeout:
                del self.workers[identity]
                self.log(f"forgot worker {entry.name} (silent for {now - entry.last_seen:.1f}s;"
                         f" {len(self.workers)} live)")

    def rows(self, version: int, now: float) -> list[dict[str, Any]]:
        """One status row per worker, by slot."""
        return [{"name": e.name, "slot": e.slot, "host": e.host, "pid": e.pid,
                 "state": e.state, "steps": e.steps, "slow_s": e.slow_s,
                 "updates": e.updates, "sps": round(e.sps, 1), "episodes": e.episodes,
                 "last_return": e.last_return, "version_lag": version - e.version,
                 "seen_s_ago": round(now - e.last_seen, 2)}
                for e in sorted(self.workers.values(), key=lambda e: e.slot)]
