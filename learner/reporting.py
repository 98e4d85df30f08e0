"""What the learner shows: interval metrics (metrics.csv, TensorBoard), status.json and the
periodic status line in its log."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from a3c.config.algorithms import algorithm
from a3c.runs.folder import process_start, write_json
from a3c.runs.metrics import REJECT_COUNTERS, MetricsLogger, columns, mean_std
from a3c.runs.status import plain_line
from a3c.wire.protocol import Episode, success_rate
from learner.base import Outcome
from learner.evaluation import Evaluation, Evaluator
from learner.roster import Roster
from learner.run import LearnerRun

STATUS_EVERY_S = 0.5
LINE_EVERY_S = 10.0
MAX_FAULT_KINDS = 50  # distinct env faults kept by message (the rest only counted)


@dataclass
class Interval:
    """Sums over one metrics interval."""

    start: float
    steps0: int
    updates0: int
    applied0: int = 0
    episodes: list[Episode] = field(default_factory=list)
    losses: dict[str, list[float]] = field(default_factory=dict)
    staleness: list[int] = field(default_factory=list)
    bytes_in: int = 0
    bytes_out: int = 0
    wait_s: float = 0.0
    evaluation: dict[str, float | None] = field(default_factory=dict)  # one that ended here

    def add_losses(self, losses: dict[str, float]) -> None:
        for k, v in losses.items():
            self.losses.setdefault(k, []).append(v)


class Reporter:
    """Interval sums and their outputs, for one run served by one learner."""

    def __init__(self, run: LearnerRun, roster: Roster, evaluator: Evaluator,
                 metrics: MetricsLogger | None, *, endpoint: str, log: Callable[[str], None],
                 lines: bool = False):
        self.run = run
        self.pid_start = process_start(os.getpid())  # with the pid, names this process
        self.roster = roster
        self.evaluator = evaluator
        self.metrics = metrics
        self.columns = set(columns(algorithm(run.cfg.algo)))
        self.endpoint = endpoint
        self.log = log
        self.lines = lines  # also log a status line every LINE_EVERY_S
        now = time.monotonic()
        c = run.counters
        self.interval = Interval(now, c.env_steps, c.updates, c.applied)
        self.last_metrics = now
        self.last_status = 0.0
        self.last_line = now
        self.rates = (0.0, 0.0)  # env steps and updates per second in the last interval
        self.action_std: float | None = None  # a Gaussian policy's, as last logged
        self.state = "training"
        self.faults: dict[str, dict[str, Any]] = {}  # why -> first worker and env, count
        self.rejections: dict[str, dict[str, Any]] = {}  # reason -> the last one, count

    def rejection(self, reason: str, detail: str, worker: str) -> None:
        """A rejected message, kept by reason for the status (the launcher says each reason
        once)."""
        seen = self.rejections.setdefault(reason, {"reason": reason, "count": 0})
        seen.update(count=seen["count"] + 1, detail=detail[:300], worker=worker)

    def env_fault(self, worker: str, env: int, why: str, count: int) -> None:
        """Count an env fault; the first of each kind is a line in the log (the launcher
        shows it from status.json)."""
        seen = self.faults.get(why)
        if seen is not None:
            seen["count"] += count
            return
        if len(self.faults) >= MAX_FAULT_KINDS:
            return
        self.faults[why] = {"why": why, "worker": worker, "env": env, "count": count}
        where = f"worker {worker}" + (f", env {env}" if env >= 0 else "")
        self.log(f"env fault ({where}): {why}" + (
            "; that env was made again and its episode dropped"
            if self.run.cfg.run.env_errors == "restart" else ""))

    def episode(self, ep: Episode, worker: str) -> None:
        self.interval.episodes.append(ep)
        if self.metrics is not None:
            try:
                self.metrics.episode(self.run.wall_s(), self.run.counters.env_steps, ep, worker)
            except OSError as e:
                self.run.write_failed("episodes.csv", e)

    def outcome(self, outcome: Outcome) -> None:
        self.interval.staleness.extend(outcome.staleness)
        self.interval.add_losses(outcome.stats)

    def evaluated(self, ev: Evaluation) -> None:
        """A periodic evaluation ended: a metrics row now, with eval/*, and a line in the
        log."""
        returns = ev.returns()
        self.interval.evaluation = {
            "eval/mean_return": _mean(returns),
            "eval/std_return": mean_std(returns)[1] if len(returns) > 1 else None,
            "eval/episodes": float(len(returns)),
            "eval/success_rate": success_rate(ev.episodes())}
        self.write_metrics(time.monotonic())
        self.log(f"evaluation {ev.id}: {self.eval_line(ev)}")

    @staticmethod
    def eval_line(ev: Evaluation) -> str:
        returns = ev.returns()
        if not returns:
            return f"no episodes came back (version {ev.version})"
        mean, std = mean_std(returns)
        rate = success_rate(ev.episodes())
        return (f"{mean:.2f} +/- {std:.2f} over {len(returns)} episodes"
                + ("" if rate is None else f", success in {rate:.0%}")
                + f" (version {ev.version}, {ev.env_steps:,} env steps, "
                f"{time.monotonic() - ev.started:.1f}s)")

    def count_bytes(self, *, received: int = 0, sent: int = 0) -> None:
        """Bytes of one message in or out (transport/bytes_*)."""
        self.interval.bytes_in += received
        self.interval.bytes_out += sent

    def periodic(self, now: float) -> None:
        """Metrics every --log-every seconds, status.json twice a second, a log line."""
        if now - self.last_metrics >= self.run.cfg.run.log_every:
            self.write_metrics(now)
        if now - self.last_status >= STATUS_EVERY_S:
            self.write_status()
        if self.lines and now - self.last_line >= LINE_EVERY_S:
            self.last_line = now
            self.log(plain_line(self.status()))

    def write_metrics(self, now: float) -> None:
        iv, c, rule = self.interval, self.run.counters, self.run.rule
        dt = max(now - iv.start, 1e-9)
        updates = c.updates - iv.updates0
        self.rates = ((c.env_steps - iv.steps0) / dt, updates / dt)
        live = len(self.roster)
        rejected = c.rejected
        values: dict[str, float | None] = {
            "charts/episodic_return": _mean([ep.ret for ep in iv.episodes]),
            "charts/episodic_length": _mean([ep.length for ep in iv.episodes]),
            "charts/success_rate": success_rate(iv.episodes),
            "charts/return_window": self.run.stop.window(),
            "charts/episodes": float(c.episodes),
            "charts/SPS": self.rates[0],
            "charts/updates_per_s": self.rates[1],
            "charts/learning_rate": rule.learning_rate(self.run.progress()),
            "transport/staleness": _mean(iv.staleness),
            "transport/dropped_stale": float(c.dropped_stale),
            "transport/sync_missed": float(c.sync_missed),
            "transport/rejected": float(sum(rejected.values())),
            **{f"transport/rejected_{r}": float(rejected[r]) for r in REJECT_COUNTERS},
            "transport/live_workers": float(live),
            "charts/env_errors": float(c.env_errors),
            "transport/bytes_in_per_s": iv.bytes_in / dt,
            "transport/bytes_out_per_s": iv.bytes_out / dt,
            "transport/bytes_per_update": (iv.bytes_in + iv.bytes_out) / updates if updates
            else None,
            "transport/worker_wait_frac": iv.wait_s / (dt * live) if live else None,
            "transport/apply_batch": (c.applied - iv.applied0) / updates if updates else None,
        }
        for k, v in iv.losses.items():
            if f"losses/{k}" in self.columns:  # its record's metrics (others are not shown)
                values[f"losses/{k}"] = _mean(v)
        if values.get("losses/action_std") is not None:  # Box actions: shown in the status
            self.action_std = values["losses/action_std"]
        values.update(iv.evaluation)
        if self.metrics is not None:
            try:
                self.metrics.row(self.run.wall_s(), c.env_steps, c.updates, values)
            except OSError as e:
                self.run.write_failed("metrics.csv", e)
        self.last_metrics = now
        self.interval = Interval(now, c.env_steps, c.updates, c.applied)

    def status(self) -> dict[str, Any]:
        """The learner's live state as a JSON-able dict (status.json, the launcher's table)."""
        now = time.monotonic()
        run, c, cfg = self.run, self.run.counters, self.run.cfg
        training = self.state == "training"  # rates mean nothing once training is over
        ev = self.evaluator.current
        return {
            "run_id": run.run_id, "state": self.state, "endpoint": self.endpoint,
            "pid": os.getpid(), "pid_start": self.pid_start, "host": socket.gethostname(),
            "algo": cfg.algo, "env": cfg.env,
            "wall_s": round(run.wall_s(), 3), "env_steps": c.env_steps,
            "updates": c.updates, "applied": c.applied, "version": run.rule.version,
            "episodes": c.episodes,
            "sps": round(self.rates[0], 1) if training else None,
            "updates_per_s": round(self.rates[1], 2) if training else None,
            "evaluation": ev.status(now) if ev is not None else None,
            "return_window": run.stop.window(), "target": run.stop.target,
            "confirmations": run.stop.confirmations,
            "target_window": cfg.stop.target_window, "total_steps": cfg.stop.total_steps,
            "time_limit": cfg.stop.time_limit, "staleness": _mean(self.interval.staleness),
            "dropped_stale": c.dropped_stale, "rejected": dict(c.rejected),
            "write_failures": dict(c.write_failures), "stop_reason": run.stop.reason,
            "env_errors": c.env_errors, "env_faults": list(self.faults.values()),
            "rejections": list(self.rejections.values()),
            "workers": self.roster.rows(run.rule.version, now),
            "action_std": self.action_std,
        }

    def write_status(self) -> None:
        self.last_status = time.monotonic()
        path = self.run.folder.status
        try:
            write_json(path, self.status(), durable=False)
        except OSError as e:
            self.run.write_failed("status.json", e)

    def close(self) -> None:
        if self.metrics is not None:
            try:
                self.metrics.close()
            except OSError as e:
                self.run.write_failed("metrics.csv", e)


def _mean(xs: list[float] | list[int]) -> float | None:
    return sum(xs) / len(xs) if xs else None
