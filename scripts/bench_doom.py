#!/usr/bin/env python
"""Benchmark: a ViZDoom scenario for 15 minutes on this machine, ``launch --workers 2``; the
training return over time, a final evaluation and uniformly random play.

With ``--algo dqn`` (the default) the pixel DQN preset: the Nature CNN on 4 stacked 84x84
frames, Double DQN, 3-step returns; with ``--algo a3c`` (or a2c, ppo) the pixel actor-critic
preset (the A3C CNN, LSTM(256), 16 envs per worker). Scenarios measured: VizdoomBasic-v1 (the
default), VizdoomDefendCenter-v1 (Sample Factory's APPO models score 24-25, after about 3.4
billion frames) and VizdoomHealthGathering-v1 (the full 2100 tics is a return of 2100).

    python scripts/bench_doom.py [--minutes 15] [--env VizdoomDefendCenter-v1] [--algo a3c]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import return_after_minutes  # noqa: E402

if __name__ == "__main__":
    return_after_minutes(__doc__, env="VizdoomBasic-v1", algo="dqn", minutes=15.0, port=5595)
