#!/usr/bin/env python
"""Benchmark: A3C (or ``--algo impala``, ...) with the CNN-LSTM on PongNoFrameskip-v4 (the v4
ALE settings: no sticky actions, the full game), ``launch --workers 2`` with the Atari preset.

Reports frames/s (4 frames per agent step) over the run, per core of this machine (the
learner shares the cores with the workers) and per worker process, and the wall-clock until
the mean of the last 10 episodes is at least +18. Anchors: pytorch-a3c reports Pong in 15
minutes with 16 processes; universe-starter-agent in 30 minutes with 16 workers and just
under 2 hours on a laptop. Target here: >= 5,000 frames/s per worker core, +18 within 45
minutes on 2 cores.

    python scripts/bench_pong.py                  # up to 45 minutes
    python scripts/bench_pong.py --minutes 5      # throughput and early learning only
    python scripts/bench_pong.py --algo impala    # IMPALA's time to +18 beside A3C's
    python scripts/bench_pong.py --env envpool:Pong-v5   # the envs stepped by EnvPool (C++)
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import first_reaching, launch, series, value_at  # noqa: E402

FRAME_SKIP = 4


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="PongNoFrameskip-v4")
    p.add_argument("--algo", default="a3c")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--minutes", type=float, default=45.0)
    p.add_argument("--target", type=float, default=18.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--run-dir", default="")
    p.add_argument("extra", nargs="*", help="more launch flags, after --")
    a = p.parse_args()
    run_dir = Path(a.run_dir or tempfile.mkdtemp(prefix="bench-pong-")) / "run"
    run = launch(run_dir, "--workers", str(a.workers), "--env", a.env, "--algo", a.algo,
                 "--seed", str(a.seed),
                 "--target-return", str(a.target), "--target-window", "10",
                 "--time-limit", str(a.minutes * 60), "--eval-episodes", "0",
                 "--bind", "tcp://127.0.0.1:5591", *a.extra,
                 timeout=a.minutes * 60 + 300)
    s, rows = run.summary, run.rows
    sps = [v for w, v in series(rows, "charts/SPS") if w > 30]
    frames = FRAME_SKIP * statistics.median(sps) if sps else 0.0
    cores = os.cpu_count() or 1
    print(f"{a.algo} on {a.env}, {a.workers} workers on {cores} cores, run folder {run_dir}")
    print(f"frames/s: {frames:,.0f} (median over the run after 30 s); per core "
          f"{frames / cores:,.0f}; per worker process {frames / a.workers:,.0f} "
          f"(target >= 5,000 per worker core)")
    # the env steps counted from 30 s to the last row: what the run as a whole got done (the
    # median of the logged rate above leans on the seconds in which few payloads landed)
    counted = series(rows, "env_steps")
    later = [(w, v) for w, v in counted if w >= 30]
    if len(later) >= 2 and later[-1][0] > later[0][0]:
        rate = FRAME_SKIP * (later[-1][1] - later[0][1]) / (later[-1][0] - later[0][0])
        print(f"frames/s from the env-step count, 30 s to the end: {rate:,.0f} (per core "
              f"{rate / cores:,.0f})")
    print(f"agent steps {s['env_steps']:,}, frames {FRAME_SKIP * s['env_steps']:,}, "
          f"updates {s['updates']:,}, episodes {s['episodes']:,}")
    reached = first_reaching(rows, "charts/return_window", a.target)
    for minute in (5, 10, 15, 20, 30, 45, 60):
        if minute * 60 <= s["wall_s"] + 1:
            v = value_at(rows, "charts/return_window", minute * 60)
            print(f"  mean of the last 10 episodes after {minute:>2} min: "
                  f"{'-' if v is None else f'{v:+.1f}'}")
    if reached is not None:
        print(f"+{a.target:g} reached after {reached / 60:.1f} min of training "
              f"({reached / 60 / 45:.2f} of the 45-minute target)")
    else:
        print(f"+{a.target:g} not reached in {s['wall_s'] / 60:.1f} min "
              f"(last mean of 10: {s['return_window']})")


if __name__ == "__main__":
    main()
