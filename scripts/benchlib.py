"""What the benchmark scripts share: run ``launch`` as its own command and read its run folder."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Run:
    wall_s: float  # the whole command, process start to exit
    summary: dict
    rows: list[dict]  # metrics.csv
    output: str


def launch(run_dir: Path, *args: str, timeout: float) -> Run:
    """``launch --workers ... ARGS`` into ``run_dir``; raises with its output if it fails."""
    cmd = [sys.executable, "-m", "a3c.cli", "launch", "--plain", "--run-dir", str(run_dir),
           *args]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout}\n"
                           f"{proc.stderr}")
    summary = json.loads((run_dir / "summary.json").read_text())
    with (run_dir / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    return Run(wall, summary, rows, proc.stdout)


def series(rows: list[dict], key: str) -> list[tuple[float, float]]:
    """(wall_s, value) for the rows where ``key`` has a value."""
    return [(float(r["wall_s"]), float(r[key])) for r in rows if r.get(key)]


def first_reaching(rows: list[dict], key: str, threshold: float) -> float | None:
    """Training seconds at the first row whose ``key`` is at least ``threshold``."""
    for wall, value in series(rows, key):
        if value >= threshold:
            return wall
    return None


def value_at(rows: list[dict], key: str, seconds: float) -> float | None:
    """The last value of ``key`` logged at or before ``seconds`` of training."""
    out = None
    for wall, value in series(rows, key):
        if wall > seconds:
            break
        out = value
    return out
