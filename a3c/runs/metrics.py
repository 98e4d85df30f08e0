"""Metrics written by the learner alone: metrics.csv rows and TensorBoard scalars.

Tags follow the common TensorBoard layout (charts/*, losses/*, transport/*); the CSV has one
column per tag after wall_s, env_steps and updates.
"""

from __future__ import annotations

import csv
import errno
import io
import math
import os
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from a3c.config.algorithms import Algorithm
from a3c.wire.protocol import REASONS, Episode

# Rejections are counted by reason: the protocol's reasons, a bug while handling a message
# ("internal", never expected), and a reply that could not be routed to a departed peer.
REJECT_COUNTERS = (*REASONS, "internal", "unroutable", "handshake")
TB_RETRY_S = 10.0

# The columns every run has, with what each means (the docs' metrics reference is built from
# these and from each algorithm record's own metrics).
HELP: dict[str, str] = {
    "charts/episodic_return": "mean return of the training episodes finished in the interval",
    "charts/episodic_length": "their mean length",
    "charts/return_window": "mean of the last --target-window episodes (the stop rule)",
    "charts/episodes": "training episodes so far",
    "charts/env_errors": "env faults so far: an env that raised or returned NaN or Inf, made "
                         "again (--env-errors)",
    "charts/SPS": "env steps per second over the interval",
    "charts/updates_per_s": "optimizer steps (qlearn: table updates) per second",
    "charts/learning_rate": "the learning rate now (annealed with --lr-anneal)",
    "eval/mean_return": "an evaluation during training (--eval-every) that ended here",
    "eval/std_return": "its standard deviation",
    "eval/episodes": "its episodes",
    "transport/staleness": "mean versions between a payload's parameters and the learner's",
    "transport/dropped_stale": "payloads dropped as too stale, so far",
    "transport/sync_missed": "live workers a synchronous step went on without, so far",
    "transport/rejected": "messages rejected, so far (by reason below)",
    **{f"transport/rejected_{r}": f"messages rejected for {r!r}, so far"
       for r in REJECT_COUNTERS},
    "transport/live_workers": "workers the learner knows now",
    "transport/bytes_in_per_s": "bytes received per second",
    "transport/bytes_out_per_s": "bytes sent per second",
    "transport/bytes_per_update": "bytes in and out per optimizer step",
    "transport/worker_wait_frac": "share of the workers' time spent waiting on the wire",
    "charts/success_rate": "share of the interval's episodes that succeeded (envs that report "
                           "info['is_success'])",
    "eval/success_rate": "share of an evaluation's episodes that succeeded",
    "transport/apply_batch": "payloads each optimizer step used, on average (a2c: the "
                             "workers at a step; a3c and pg with --apply-batch auto: the "
                             "gradients that arrived together)",
}
CHARTS = ("charts/episodic_return", "charts/episodic_length", "charts/return_window",
          "charts/episodes", "charts/SPS", "charts/updates_per_s", "charts/learning_rate")
# after the algorithm's own losses/* columns (its record's metrics)
SHARED = ("eval/mean_return", "eval/std_return", "eval/episodes", "transport/staleness",
          "transport/dropped_stale", "transport/sync_missed", "transport/rejected",
          *(f"transport/rejected_{r}" for r in REJECT_COUNTERS), "transport/live_workers",
          "transport/bytes_in_per_s", "transport/bytes_out_per_s", "transport/bytes_per_update",
          "transport/worker_wait_frac", "charts/success_rate", "eval/success_rate",
          "charts/env_errors", "transport/apply_batch")


def mean_std(values: list[float]) -> tuple[float, float]:
    """The mean and population standard deviation (0 for one value, NaN for none, NaN where a
    value is not finite: statistics.pstdev raises AttributeError on NaN, and an env that
    returns NaN rewards must not crash the learner's summary)."""
    if not values:
        return math.nan, math.nan
    arr = np.asarray(values, dtype=np.float64)
    if not np.isfinite(arr).all():
        return float(np.mean(arr)), math.nan
    return float(arr.mean()), float(arr.std())


def columns(algo: Algorithm) -> tuple[str, ...]:
    """metrics.csv's columns after wall_s, env_steps and updates (and TensorBoard's tags) for
    a run of ``algo``: the charts, the losses its record declares, evaluation and transport."""
    return (*CHARTS, *(m.tag for m in algo.metrics), *SHARED)


# success: 1 or 0 where the env reports info["is_success"], else empty
EPISODE_COLUMNS = ("wall_s", "env_steps", "return", "length", "worker", "success")


MAX_PENDING_ROWS = 100_000  # rows held while their file cannot be written (a full disk)


class RowFile:
    """A CSV file that only ever holds whole rows: rows are formatted in memory and appended
    with one write of whole lines; a write the disk cuts short is undone (the file truncated
    back) and its rows kept for the next flush, so a full disk loses no row and garbles none
    (up to MAX_PENDING_ROWS held)."""

    def __init__(self, path: Path, header: tuple[str, ...]):
        self.path = path
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self.pending: deque[str] = deque(maxlen=MAX_PENDING_ROWS)  # the oldest go first
        self._buf = io.StringIO()
        self._writer = csv.writer(self._buf)
        # a resumed run appends under the header its file has (an older version's columns)
        self.header = _header(path) if os.fstat(self.fd).st_size else header
        if self.header is header:
            self.add(header)
            self.flush()

    def add(self, row: list[Any] | tuple[Any, ...]) -> None:
        self._buf.seek(0)
        self._buf.truncate()
        self._writer.writerow(row)
        self.pending.append(self._buf.getvalue())

    def flush(self) -> None:
        """Append the pending rows (OSError when the disk refuses them; they stay pending)."""
        if not self.pending:
            return
        data = "".join(self.pending).encode()
        size = os.fstat(self.fd).st_size
        try:
            written = os.write(self.fd, data)
            if written < len(data):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        except OSError:
            try:
                os.ftruncate(self.fd, size)
            except OSError:
                pass
            raise
        self.pending.clear()

    def close(self) -> None:
        try:
            self.flush()
        finally:
            os.close(self.fd)


def _header(path: Path) -> tuple[str, ...]:
    with path.open(newline="") as f:
        return tuple(next(csv.reader(f), ()))


class MetricsLogger:
    """Appends rows to metrics.csv, one row per finished episode to episodes.csv, and the
    same scalars to TensorBoard event files."""

    def __init__(self, folder: Path, columns: tuple[str, ...], *, tensorboard: bool = True,
                 tracker: Any = None,
                 on_error: Callable[[str, OSError], None] | None = None,
                 purge_step: int | None = None):
        self.folder = Path(folder)
        self.tracker = tracker  # a3c.runs.tracking.WandbTracker, when --wandb
        # a failed TensorBoard write (a full disk) is reported here; its writer is dropped and
        # a new event file opened TB_RETRY_S later
        self.on_error = on_error
        self._tb_wanted = tensorboard
        self._tb_retry_at = 0.0
        # a resumed run: TensorBoard hides the events past its checkpoint's env steps
        self._purge_step = purge_step
        self.columns = columns
        self._file = RowFile(self.folder / "metrics.csv", ("wall_s", "env_steps", "updates",
                                                           *columns))
        self._cells = self._file.header[3:]  # the tags of the file's columns, in order
        self._episodes = RowFile(self.folder / "episodes.csv", EPISODE_COLUMNS)
        self._last_flush = 0.0
        self._tb: Any = None
        if tensorboard:
            self._open_tb()

    def _open_tb(self) -> None:
        # start-up cost: torch, only with TensorBoard on
        from torch.utils.tensorboard import SummaryWriter

        self._tb = SummaryWriter(log_dir=str(self.folder), flush_secs=10,
                                 purge_step=self._purge_step)
        self._purge_step = None  # once

    def _scalar(self, tag: str, value: float, step: int) -> None:
        """One TensorBoard scalar; a failed write drops the writer until TB_RETRY_S later."""
        if self._tb is None:
            if not self._tb_wanted or time.monotonic() < self._tb_retry_at:
                return
            try:
                self._open_tb()
            except OSError as e:
                self._tb_failed(e)
                return
        try:
            self._tb.add_scalar(tag, value, step)
        except OSError as e:
            self._tb_failed(e)

    def _tb_failed(self, err: OSError) -> None:
        writer, self._tb = self._tb, None
        self._tb_retry_at = time.monotonic() + TB_RETRY_S
        if writer is not None:
            try:
                writer.close()
            except OSError:
                pass
        if self.on_error is not None:
            self.on_error("tensorboard", err)

    def row(self, wall_s: float, env_steps: int, updates: int,
            values: dict[str, float | None]) -> None:
        """One CSV row (missing or non-finite values left empty) and its TensorBoard scalars."""
        unknown = set(values) - set(self.columns)
        if unknown:
            raise KeyError(f"unknown metric tags {sorted(unknown)}")
        tracked = {tag: v for tag in self.columns
                   if (v := values.get(tag)) is not None and math.isfinite(v)}
        cells = [f"{tracked[tag]:.6g}" if tag in tracked else "" for tag in self._cells]
        if self.tracker is not None:
            self.tracker.log(tracked, env_steps)
        self._file.add([f"{wall_s:.3f}", env_steps, updates, *cells])
        for tag, v in tracked.items():
            self._scalar(tag, v, env_steps)
        self._episodes.flush()  # episodes first: a metrics row never runs ahead of them
        self._file.flush()

    def episode(self, wall_s: float, env_steps: int, ep: Episode, worker: str) -> None:
        """One finished training episode: a row of episodes.csv and TensorBoard scalars."""
        success = "" if ep.success is None else int(ep.success)
        self._episodes.add([f"{wall_s:.3f}", env_steps, f"{ep.ret:.6g}", ep.length, worker,
                            success])
        self._scalar("charts/episode_return", ep.ret, env_steps)
        self._scalar("charts/episode_length", ep.length, env_steps)
        if wall_s - self._last_flush >= 1.0:
            self._last_flush = wall_s
            self._episodes.flush()

    def close(self) -> None:
        if self._tb is not None:
            try:
                self._tb.close()
            except OSError as e:
                self._tb_failed(e)
        try:
            self._episodes.close()
        finally:
            self._file.close()
