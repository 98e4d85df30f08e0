"""The run folder and crash-safe file writes.

runs/<name>/
    config.yaml       the resolved config
    checkpoints/      atomic checkpoints and their index (see a3c.runs.checkpoint)
    events.out.tfevents.*  TensorBoard
    metrics.csv       one row per log interval
    episodes.csv      one row per finished training episode
    learner.lock      the learner that owns the folder (host, pid), while it runs
    status.json       the learner's live state, rewritten about twice a second
    summary.json      written once at the end
    logs/             process logs when started by ``launch``
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import socket
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from a3c.errors import UserError
from a3c.wire.transport import connect_address


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` so that ``path`` holds either the old or the new content, never a mix:
    a temp file in the same folder, fsync, rename over, fsync the folder."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def write_json(path: Path, obj: Any, *, durable: bool = True) -> None:
    """JSON to ``path`` atomically (``durable=False`` skips the fsyncs for status files)."""
    data = (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode()
    if durable:
        atomic_write(path, data)
        return
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def read_json(path: Path) -> Any | None:
    """The JSON in ``path``, or None if it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def default_run_dir(env: str, algo: str) -> Path:
    """runs/<env>-<algo>-<YYYYmmdd-HHMMSS>[-n], not yet existing."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", f"{env}-{algo}-{time.strftime('%Y%m%d-%H%M%S')}")
    path = Path("runs") / stem
    n = 1
    while path.exists():
        n += 1
        path = Path("runs") / f"{stem}-{n}"
    return path


class RunDir:
    """Paths of one run and the files only the learner writes."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.checkpoints = self.path / "checkpoints"
        self.config = self.path / "config.yaml"
        self.metrics = self.path / "metrics.csv"
        self.episodes = self.path / "episodes.csv"
        self.status = self.path / "status.json"
        self.summary = self.path / "summary.json"
        self.logs = self.path / "logs"

    def holds_run(self) -> bool:
        """True if a learner already wrote a run here (so starting afresh would overwrite it)."""
        return (self.summary.exists() or self.metrics.exists()
                or (self.checkpoints.is_dir() and any(self.checkpoints.iterdir())))

    def create(self, config_yaml: str) -> None:
        """Make the folders and write the resolved config; refuse to overwrite a run."""
        if self.holds_run():
            raise UserError(f"{self.path} already holds a run; pass a new --run-dir")
        try:
            self.checkpoints.mkdir(parents=True, exist_ok=True)
            self.logs.mkdir(exist_ok=True)
        except OSError as e:
            raise UserError(f"cannot create run folder {self.path}: {e.strerror}") from None
        atomic_write(self.config, config_yaml.encode())


def process_start(pid: int) -> int | None:
    """When process ``pid`` started (clock ticks since boot, /proc/PID/stat field 22), or None
    where that cannot be read. A pid and its start time name one process: a container that
    restarts reuses its pids (its learner is pid 7 again), and a host reuses them in time."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return int(stat.rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def is_process(pid: object, start: object) -> bool:
    """True if ``pid`` is a live process and, when ``start`` is given, the one that started
    then (not a later process given the same pid)."""
    if not isinstance(pid, int) or pid <= 0:
        return False
    now = process_start(pid)
    if now is None:  # no /proc: whether the pid is live at all
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    return start is None or start == now


LOCK = "learner.lock"
LOCK_FRESH_S = 30.0  # a lock held on another host counts as live if refreshed this recently


class RunLock:
    """One learner per run folder: ``learner.lock`` holds the owner's host and pid under an
    flock kept for the learner's life (released by the kernel when the process dies), and is
    emptied on a clean exit. A lock that names a process that is gone (its flock free, and on
    another host, not refreshed for LOCK_FRESH_S) is taken over with a message."""

    def __init__(self, path: Path, fd: int):
        self.path = path
        self.fd = fd
        self.last_refresh = time.monotonic()

    @classmethod
    def acquire(cls, folder: Path, log: Any) -> RunLock:

        folder = Path(folder)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd = os.open(folder / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise UserError(f"cannot lock run folder {folder}: {e.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise UserError(f"run folder {folder} is in use by "
                            f"{_holder(_read_lock(folder / LOCK) or {})}; "
                            "two learners would mix its checkpoints and metrics (stop that "
                            "one first, or resume a copy of the folder)") from None
        held = _read_lock(folder / LOCK)
        host = socket.gethostname()
        if held and held.get("host") not in (None, host):
            age = time.time() - os.fstat(fd).st_mtime
            if age < LOCK_FRESH_S:
                os.close(fd)
                raise UserError(f"run folder {folder} is in use by {_holder(held)} "
                                f"(its lock was refreshed {age:.0f}s ago)")
        if held:
            log(f"took over the stale lock of {_holder(held)}, which is no longer running")
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps({"host": host, "pid": os.getpid(),
                                  "since": time.strftime("%Y-%m-%d %H:%M:%S")}).encode(), 0)
        os.fsync(fd)
        return cls(folder / LOCK, fd)

    def refresh(self, every: float = 5.0) -> None:
        """Touch the lock (how a learner on another host sees that this one lives)."""
        now = time.monotonic()
        if now - self.last_refresh >= every:
            self.last_refresh = now
            try:
                os.utime(self.fd)
            except OSError:
                pass

    def release(self) -> None:
        """Empty the lock (a clean exit leaves nothing to take over) and drop the flock."""
        try:
            os.ftruncate(self.fd, 0)
        except OSError:
            pass
        os.close(self.fd)


def _read_lock(path: Path) -> dict[str, Any] | None:
    """The holder a lock file names (None when it is empty: released cleanly)."""
    data = read_json(path)
    return data if isinstance(data, dict) else None


def _holder(held: dict[str, Any]) -> str:
    return (f"the learner with pid {held.get('pid', '?')} on host {held.get('host', '?')} "
            f"(since {held.get('since', '?')})")


def trim_rows(path: Path, env_steps: int) -> int:
    """Drop the CSV rows of ``path`` whose env_steps column (the second) is past ``env_steps``
    (written after the checkpoint a run resumes from); the number dropped."""
    try:
        lines = Path(path).read_text().splitlines(keepends=True)
    except OSError:
        return 0
    if not lines:
        return 0
    kept = [lines[0]]
    for line in lines[1:]:
        if not line.endswith("\n"):
            continue  # a row a crash cut short
        try:
            if int(float(line.split(",", 2)[1])) > env_steps:
                continue
        except (IndexError, ValueError):
            continue  # a row a crash cut short
        kept.append(line)
    dropped = len(lines) - len(kept)
    if dropped:
        atomic_write(Path(path), "".join(kept).encode())
    return dropped


def await_learner(folder: str, patience: float, log: Callable[[str], None]) -> tuple[str, str]:
    """The address and run id of the learner serving ``folder`` on this host, once it listens
    (its status.json names a live process here); a UserError after ``patience`` seconds
    (0: wait as long as it takes)."""
    path = Path(folder) / "status.json"
    start = time.monotonic()
    said = False
    while True:
        status = read_json(path)
        if isinstance(status, dict) and status.get("host") == socket.gethostname() \
                and is_process(status.get("pid"), status.get("pid_start")) \
                and isinstance(status.get("endpoint"), str) and status.get("run_id"):
            return connect_address(status["endpoint"]), str(status["run_id"])
        if not said:
            log(f"waiting for the learner of {folder} to listen")
            said = True
        if patience and time.monotonic() - start > patience:
            raise UserError(f"no learner listened for {folder} within {patience:.0f}s")
        time.sleep(0.05)
