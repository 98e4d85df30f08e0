"""The run folder and crash-safe file writes.

runs/<name>/
    config.yaml       the resolved config
    checkpoints/      atomic checkpoints and their index (see a3c.checkpoint)
    events.out.tfevents.*  TensorBoard
    metrics.csv       one row per log interval
    status.json       the learner's live state, rewritten about twice a second
    summary.json      written once at the end
    logs/             process logs when started by ``launch``
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import time
from pathlib import Path
from typing import Any

from a3c.errors import UserError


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
