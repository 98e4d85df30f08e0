#!/usr/bin/env python
"""Benchmark: A3C on MinAtar Breakout (``launch --workers 2``, the MinAtar preset: the small
CNN, 16 envs per worker), the return reached after 10 minutes on this machine.

    python scripts/bench_minatar.py [--minutes 10] [--env MinAtar/Breakout-v1]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import launch, series, value_at  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="MinAtar/Breakout-v1")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--algo", default="a3c")
    a = p.parse_args()
    run_dir = Path(tempfile.mkdtemp(prefix="bench-minatar-")) / "run"
    run = launch(run_dir, "--workers", str(a.workers), "--env", a.env, "--algo", a.algo,
                 "--seed", str(a.seed), "--target-return", "none",
                 "--time-limit", str(a.minutes * 60), "--eval-episodes", "100",
                 "--bind", "tcp://127.0.0.1:5592", timeout=a.minutes * 60 + 300)
    s, rows = run.summary, run.rows
    sps = [v for w, v in series(rows, "charts/SPS") if w > 10]
    print(f"{a.algo} on {a.env}, {a.workers} workers, run folder {run_dir}")
    print(f"env steps {s['env_steps']:,} in {s['wall_s']:.0f} s "
          f"({statistics.median(sps) if sps else 0:,.0f} steps/s median), "
          f"{s['updates']:,} updates, {s['episodes']:,} episodes")
    for minute in (1, 2, 5, 10, 20):
        if minute * 60 <= s["wall_s"] + 1:
            v = value_at(rows, "charts/return_window", minute * 60)
            print(f"  mean training return (last 20 episodes) after {minute:>2} min: "
                  f"{'-' if v is None else f'{v:.2f}'}")
    print(f"final evaluation: {s['eval_return_mean']:.2f} +/- {s['eval_return_std']:.2f} "
          f"over {s['eval_episodes']} episodes (sampled actions)")


if __name__ == "__main__":
    main()
