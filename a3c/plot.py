"""Learning curves from run folders' metrics.csv, drawn with matplotlib (Agg, no display).

One line per run: the training episodes' mean return per logged row, smoothed with a moving
average, with a band of one moving standard deviation; x is env steps or wall seconds.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from a3c.errors import UserError

RETURN = "charts/episodic_return"
X_AXES = ("env_steps", "wall_s")


def read_curve(run_dir: str, x: str) -> tuple[np.ndarray, np.ndarray]:
    """(x, return) of the rows of ``run_dir``/metrics.csv that logged a return."""
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        raise UserError(f"{run_dir}: no metrics.csv (is it a run folder?)")
    xs, ys = [], []
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or RETURN not in reader.fieldnames:
            raise UserError(f"{path} has no {RETURN} column")
        for row in reader:
            if row.get(RETURN) and row.get(x):
                xs.append(float(row[x]))
                ys.append(float(row[RETURN]))
    if not xs:
        raise UserError(f"{path}: no episode has finished yet, nothing to plot")
    return np.asarray(xs), np.asarray(ys)


def smooth(y: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Trailing moving mean and standard deviation over at most ``window`` points."""
    mean, std = np.empty_like(y), np.empty_like(y)
    for i in range(len(y)):
        part = y[max(0, i - window + 1): i + 1]
        mean[i], std[i] = part.mean(), part.std()
    return mean, std


def plot_runs(run_dirs: list[str], out: str, *, x: str = "env_steps", window: int = 10,
              title: str | None = None, size: tuple[float, float] = (10.0, 6.0),
              dpi: int = 100) -> list[str]:
    """Write a PNG of the runs' curves; returns the labels of the lines drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if x not in X_AXES:
        raise UserError(f"--x must be one of {', '.join(X_AXES)}, got {x!r}")
    if window < 1:
        raise UserError("--window must be >= 1")
    curves = [(Path(d).name or d, *read_curve(d, x)) for d in run_dirs]
    fig, ax = plt.subplots(figsize=size)
    for label, xs, ys in curves:
        mean, std = smooth(ys, window)
        (line,) = ax.plot(xs, mean, label=label)
        ax.fill_between(xs, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    ax.set_xlabel("env steps" if x == "env_steps" else "wall-clock seconds")
    ax.set_ylabel("episode return (training)")
    ax.set_title(title or "learning curves")
    ax.grid(alpha=0.3)
    ax.legend()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    labels = [str(line.get_label()) for line in ax.get_lines()]
    plt.close(fig)
    return labels
