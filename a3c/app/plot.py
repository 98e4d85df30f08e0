"""Learning curves of run folders, drawn with matplotlib (Agg, no display).

One line per run: the training episodes' returns from episodes.csv (one row per episode),
smoothed over the last ``window`` episodes (by default the run's own --target-window, so the
curve is the stop rule's running mean), with a band of one moving standard deviation; x is
env steps or wall seconds. The run's target return is a dashed line and, where the run was
solved, the point where the stop rule fired is marked. Runs from before episodes.csv existed
are read from metrics.csv (one mean per logged row).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from a3c.errors import UserError

RETURN = "charts/episodic_return"
X_AXES = ("env_steps", "wall_s")


@dataclass
class Curve:
    """One run's points and what its summary says of them."""

    label: str
    x: np.ndarray
    returns: np.ndarray
    mean: np.ndarray  # smoothed over the last ``window`` episodes
    std: np.ndarray
    window: int
    target: float | None
    solved_at: float | None  # x where the stop rule fired, if it was solved
    per_episode: bool  # from episodes.csv (else one mean per metrics row)


def _summary(run_dir: Path) -> dict[str, object]:
    try:
        data = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _read(path: Path, x: str, y: str) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = [], []
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or y not in reader.fieldnames:
            raise UserError(f"{path} has no {y} column")
        for row in reader:
            if row.get(y) and row.get(x):
                xs.append(float(row[x]))
                ys.append(float(row[y]))
    return np.asarray(xs), np.asarray(ys)


def read_curve(run_dir: str, x: str, window: int | None = None) -> Curve:
    """The curve of one run folder (``window`` None: the run's --target-window, else 20)."""
    folder = Path(run_dir)
    episodes, metrics = folder / "episodes.csv", folder / "metrics.csv"
    if episodes.is_file():
        xs, ys = _read(episodes, x, "return")
        per_episode = True
    elif metrics.is_file():
        xs, ys = _read(metrics, x, RETURN)
        per_episode = False
    else:
        raise UserError(f"{run_dir}: no episodes.csv or metrics.csv (is it a run folder?)")
    if not len(xs):
        raise UserError(f"{run_dir}: no episode has finished yet, nothing to plot")
    summary = _summary(folder)
    tw = summary.get("target_window")
    w = window or (tw if isinstance(tw, int) and tw > 0 else 20)
    mean, std = smooth(ys, w)
    target = summary.get("target_return")
    solved_at = float(xs[-1]) if summary.get("solved") else None
    return Curve(folder.name or run_dir, xs, ys, mean, std, w,
                 float(target) if isinstance(target, (int, float)) else None, solved_at,
                 per_episode)


def smooth(y: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Trailing moving mean and standard deviation over at most ``window`` points."""
    c = np.cumsum(np.concatenate([[0.0], y]))
    c2 = np.cumsum(np.concatenate([[0.0], y * y]))
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(0, idx - window)
    n = idx - lo
    mean = (c[idx] - c[lo]) / n
    var = np.maximum(0.0, (c2[idx] - c2[lo]) / n - mean * mean)
    return mean, np.sqrt(var)


def plot_runs(run_dirs: list[str], out: str, *, x: str = "env_steps", window: int | None = None,
              title: str | None = None, size: tuple[float, float] = (10.0, 6.0),
              dpi: int = 100) -> list[Curve]:
    """Write a PNG of the runs' curves; returns the curves drawn."""
    import matplotlib  # start-up cost; its backend is chosen before pyplot loads

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after matplotlib.use

    if x not in X_AXES:
        raise UserError(f"--x must be one of {', '.join(X_AXES)}, got {x!r}")
    if window is not None and window < 1:
        raise UserError("--window must be >= 1")
    curves = [read_curve(d, x, window) for d in run_dirs]
    fig, ax = plt.subplots(figsize=size)
    targets = set()
    for c in curves:
        what = f"mean of {c.window} episodes" if c.per_episode else f"{c.window} log rows"
        (line,) = ax.plot(c.x, c.mean, label=f"{c.label} ({what})")
        ax.fill_between(c.x, c.mean - c.std, c.mean + c.std, color=line.get_color(), alpha=0.2)
        if c.solved_at is not None:
            ax.plot([c.solved_at], [c.mean[-1]], marker="*", markersize=14,
                    color=line.get_color(), linestyle="none")
            ax.annotate("solved", (c.solved_at, c.mean[-1]), textcoords="offset points",
                        xytext=(6, 6))
        if c.target is not None:
            targets.add(c.target)
    for t in sorted(targets):
        ax.axhline(t, linestyle="--", color="gray", linewidth=1)
        ax.annotate(f"target {t:g}", (0, t), xycoords=("axes fraction", "data"),
                    textcoords="offset points", xytext=(4, 4), color="gray")
    ax.set_xlabel("env steps" if x == "env_steps" else "wall-clock seconds of training")
    ax.set_ylabel("episode return (training)")
    ax.set_title(title or "learning curves")
    ax.grid(alpha=0.3)
    ax.legend()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return curves
