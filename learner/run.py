"""A run's durable state: its counters, its checkpoints (written on their schedule, restored
on --resume) and its summary. The learner alone writes these files (a3c.runs.folder has the paths,
a3c.runs.checkpoint the crash-safe writes)."""

from __future__ import annotations

import dataclasses
import math
import statistics
import sys
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from a3c.config.schema import TrainConfig
from a3c.errors import UserError
from a3c.runs.checkpoint import (
    encode_checkpoint,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
    set_aside,
    tidy,
)
from a3c.runs.folder import RunDir, RunLock, atomic_write, trim_rows, write_json
from learner.base import Rule
from learner.evaluation import Evaluation
from learner.shards import ShardSet
from learner.stoprules import StopRules

CHECKPOINT_FORMAT = 1
BEST = "best.pt"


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
    write_failures: Counter[str] = field(default_factory=Counter)  # by file kind
    env_errors: int = 0  # env faults the workers' envs were made again for
    applied: int = 0  # payloads the updates used (a batched or synchronous step uses several)

    def state_dict(self) -> dict[str, Any]:
        return {"env_steps": self.env_steps, "updates": self.updates, "episodes": self.episodes,
                "dropped_stale": self.dropped_stale, "sync_missed": self.sync_missed,
                "train_wall_s": self.train_wall_s, "rejected": dict(self.rejected),
                "write_failures": dict(self.write_failures), "env_errors": self.env_errors,
                "applied": self.applied}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Counters:
        return cls(env_steps=int(state["env_steps"]), updates=int(state["updates"]),
                   episodes=int(state["episodes"]), dropped_stale=int(state["dropped_stale"]),
                   sync_missed=int(state.get("sync_missed", 0)),
                   train_wall_s=float(state["train_wall_s"]),
                   rejected=Counter({str(k): int(v) for k, v in state["rejected"].items()}),
                   write_failures=Counter({str(k): int(v) for k, v in
                                           state.get("write_failures", {}).items()}),
                   env_errors=int(state.get("env_errors", 0)),
                   applied=int(state.get("applied", state["updates"])))


@dataclass
class Restored:
    """What a resumed run carries over from its checkpoint."""

    run_id: str
    counters: Counters
    recent: list[float]
    checkpoint: Path

    @property
    def env_steps(self) -> int:
        return self.counters.env_steps


def restore(folder: RunDir, rule: Rule, signature: str, log: Callable[[str], None]) -> Restored:
    """Load the newest good checkpoint of ``folder`` into ``rule``; set damaged ones aside."""
    tidy(folder.checkpoints, log)
    loaded = load_checkpoint(folder.path, log=log)
    if loaded.damaged:
        set_aside(loaded.damaged)
    ckpt = loaded.payload
    if ckpt.get("signature") != signature:
        raise UserError(f"{loaded.path} holds model {ckpt.get('signature')}, but these settings "
                        f"build {signature}: resume with the run's own model settings")
    rule.load_state_dict(ckpt)
    torch.set_rng_state(ckpt["rng"]["torch"])
    steps = int(ckpt["counters"]["env_steps"])
    log(f"resumed from {loaded.path}: version {rule.version}, {steps:,} env steps")
    for rows in (folder.metrics, folder.episodes):
        dropped = trim_rows(rows, steps)
        if dropped:
            log(f"dropped {dropped} rows of {rows.name} written after that checkpoint")
    return Restored(str(ckpt["run_id"]), Counters.from_state(ckpt["counters"]),
                    [float(x) for x in ckpt.get("recent_returns", [])], loaded.path)


class LearnerRun:
    """One run as the learner holds it: folder, id, counters, training clock, checkpoints."""

    def __init__(self, folder: RunDir, cfg: TrainConfig, rule: Rule, signature: str,
                 stop: StopRules, restored: Restored | None = None,
                 log: Callable[[str], None] | None = None, lock: RunLock | None = None):
        self.folder = folder
        self.lock = lock  # this learner's hold on the folder (refreshed while it serves)
        self.log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.cfg = cfg
        self.rule = rule
        self.signature = signature
        self.stop = stop
        self.restored = restored
        self.run_id = restored.run_id if restored else uuid.uuid4().hex[:12]
        self.counters = restored.counters if restored else Counters()
        self.started = time.monotonic()
        self.wall0 = self.counters.train_wall_s
        self.last_checkpoint = self.started
        self.last_checkpoint_updates = self.counters.updates
        self.best: dict[str, Any] | None = None  # the best periodic evaluation (best.pt)
        self.failed_in_a_row = 0  # checkpoint writes failed since the last good one
        self.fault: str | None = None  # the env fault that stopped the run (env_error)
        self.last_error: str | None = None  # why the last checkpoint write failed
        self.last_logged: dict[str, float] = {}  # write-failure lines, per file kind
        self.shards: ShardSet | None = None  # --learner-shards: the other slices' holders

    def begin(self) -> None:
        """Start the training clock (serving begins; setting up is not training)."""
        self.started = self.last_checkpoint = time.monotonic()

    def wall_s(self) -> float:
        """Seconds of training, a resumed run's earlier ones included."""
        return self.wall0 + time.monotonic() - self.started

    def progress(self) -> float:
        """Env steps over the step budget (schedules anneal over it)."""
        return self.counters.env_steps / self.cfg.stop.total_steps

    def checkpoint(self) -> Path | None:
        """Write a checkpoint now (model, optimizer, counters, returns window, RNG); None if
        the write failed. A failed write (a full disk, a lost mount) is logged and counted,
        leaves the previous checkpoint and its index as they were, and is retried at the next
        interval; --checkpoint-retries failures in a row stop the run ('checkpoint_failed')."""
        self.counters.train_wall_s = self.wall_s()
        self.last_checkpoint = time.monotonic()
        self.last_checkpoint_updates = self.counters.updates
        payload = {"format": CHECKPOINT_FORMAT, "run_id": self.run_id,
                   "signature": self.signature, "config": dataclasses.asdict(self.cfg),
                   **self.rule.state_dict(), "counters": self.counters.state_dict(),
                   "recent_returns": list(self.stop.recent),
                   "rng": {"torch": torch.get_rng_state()}}
        if self.shards is not None:  # the whole vector's state, every shard's slice in it
            if not self.shards.complete():
                self.log("checkpoint skipped: not every learner shard gave its state")
                return None
            payload["optimizer"] = self.shards.optimizer_state(payload["optimizer"])
            payload["shards"] = self.shards.describe()
        try:
            path = save_checkpoint(self.folder.checkpoints, payload, self.counters.updates,
                                   self.cfg.run.keep_checkpoints)
        except OSError as e:
            self.failed_in_a_row += 1
            self.counters.write_failures["checkpoint"] += 1
            self.last_error = e.strerror or str(e)
            bound = self.cfg.run.checkpoint_retries
            good = self.last_good()
            self.log(f"checkpoint write failed ({self.last_error}): "
                     f"{good or 'no checkpoint yet'} stays the newest; "
                     f"{self.failed_in_a_row} of {bound} failures in a row"
                     + ("" if self.failed_in_a_row >= bound else
                        f", retrying in {self.cfg.run.checkpoint_every:g}s"))
            if self.failed_in_a_row >= bound:
                self.stop.request("checkpoint_failed")
            return None
        self.failed_in_a_row = 0
        return path

    def final_checkpoint(self) -> Path | None:
        """The last checkpoint of a run, retried (a disk full for a moment must not cost the
        run its end)."""
        return _retried(self.checkpoint)

    def last_good(self) -> Path | None:
        """The newest checkpoint the index names (the one a resume would load)."""
        return latest_checkpoint(self.folder.checkpoints)

    def write_failed(self, what: str, err: OSError) -> None:
        """A write of the run's other files (metrics, status, best.pt) failed: counted, and
        logged at most once a minute per kind; training goes on."""
        self.counters.write_failures[what] += 1
        now = time.monotonic()
        if now - self.last_logged.get(what, -math.inf) >= 60.0:
            self.last_logged[what] = now
            self.log(f"writing {what} failed ({err.strerror or err}); "
                     f"{self.counters.write_failures[what]} failures so far, going on")

    def checkpoint_if_due(self, now: float) -> None:
        """Checkpoint every --checkpoint-every seconds and --checkpoint-every-updates."""
        every = self.cfg.run.checkpoint_every_updates
        due = (now - self.last_checkpoint >= self.cfg.run.checkpoint_every
               or (every and self.counters.updates >= self.last_checkpoint_updates + every))
        if self.shards is None:
            if due:
                self.checkpoint()
        elif self.shards.collecting:  # asked the shards for their state: written once all gave it
            if self.shards.complete():
                self.checkpoint()
        elif due:
            self.shards.request_collect()

    def save_best(self, ev: Evaluation) -> Path:
        """checkpoints/best.pt: the parameters of the best evaluation so far (a checkpoint
        `a3c eval` and `a3c play` load), written atomically."""
        returns = ev.returns()
        payload = {"format": CHECKPOINT_FORMAT, "run_id": self.run_id,
                   "signature": self.signature, "config": dataclasses.asdict(self.cfg),
                   "model": ev.state, "version": ev.version, "env_steps": ev.env_steps,
                   "eval_returns": returns}
        path = self.folder.checkpoints / BEST
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, encode_checkpoint(payload))  # OSError: the caller counts it
        self.best = {"mean": statistics.fmean(returns), "episodes": len(returns),
                     "env_steps": ev.env_steps, "version": ev.version, "checkpoint": str(path)}
        return path

    def write_summary(self, summary: dict[str, Any]) -> bool:
        """summary.json, retried like the final checkpoint; False if it could not be written."""

        def write() -> Path | None:
            try:
                write_json(self.folder.summary, summary)
                return self.folder.summary
            except OSError as e:
                self.write_failed("summary", e)
                return None

        return _retried(write) is not None


FINAL_ATTEMPTS, FINAL_PAUSE_S = 10, 1.0  # the end of a run waits up to 10 s for disk space


def _retried(write: Callable[[], Path | None]) -> Path | None:
    """``write()`` until it gives a path, FINAL_ATTEMPTS times FINAL_PAUSE_S apart."""
    for attempt in range(FINAL_ATTEMPTS):
        if attempt:
            time.sleep(FINAL_PAUSE_S)
        path = write()
        if path is not None:
            return path
    return None
