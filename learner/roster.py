"""The learner's roster of workers: who is live, their slots, what each has done."""

from __future__ import annotations

import time
from collections.abc import Callable, Container, Iterator
from dataclasses import dataclass, field
from typing import Any

from a3c.protocol import ProtocolError, Stats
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


class Roster:
    """Live workers by identity. Slots are handed out once per identity and never reused."""

    def __init__(self, max_workers: int, log: Callable[[str], None]):
        self.max_workers = max_workers
        self.log = log
        self.workers: dict[bytes, WorkerEntry] = {}
        self.next_slot = 0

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

    def admit(self, identity: bytes, *, host: str = "", pid: int = 0,
              verb: str = "joined") -> WorkerEntry:
        """The entry of ``identity``, registering it if new (ProtocolError 'full' when the
        roster is at --max-workers); marks it seen now. A hello names the process behind the
        identity (a restarted worker keeps its name, not its pid)."""
        entry = self.workers.get(identity)
        if entry is not None and pid and (pid, host[:100]) != (entry.pid, entry.host):
            entry.pid, entry.host = pid, host[:100]
            self.log(f"worker {entry.name} is now process {pid} on {host[:100]}")
        if entry is None:
            if len(self.workers) >= self.max_workers:
                raise ProtocolError("full", f"{self.max_workers} workers already known")
            now = time.monotonic()
            entry = WorkerEntry(name=identity.decode(errors="replace")[:80],
                                slot=self.next_slot, host=host[:100], pid=pid, last_seen=now,
                                joined=now)
            self.next_slot += 1
            self.workers[identity] = entry
            self.log(f"worker {entry.name} {verb} (slot {entry.slot}, {len(self.workers)} live)")
        entry.last_seen = time.monotonic()
        return entry

    def record(self, entry: WorkerEntry, stats: Stats) -> None:
        """A worker's own counters from its report."""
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
                 "state": e.state, "steps": e.steps,
                 "updates": e.updates, "sps": round(e.sps, 1), "episodes": e.episodes,
                 "last_return": e.last_return, "version_lag": version - e.version,
                 "seen_s_ago": round(now - e.last_seen, 2)}
                for e in sorted(self.workers.values(), key=lambda e: e.slot)]
