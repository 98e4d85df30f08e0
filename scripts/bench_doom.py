#!/usr/bin/env python
"""Benchmark: DQN on VizdoomBasic-v1 (``launch --workers 2 --algo dqn``, the pixel DQN preset:
the Nature CNN on 4 stacked 84x84 frames, Double DQN, 3-step returns), the mean return
reached after 15 minutes on this machine.

    python scripts/bench_doom.py [--minutes 15] [--env VizdoomBasic-v1] [--algo dqn]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import return_after_minutes  # noqa: E402

if __name__ == "__main__":
    return_after_minutes(__doc__, env="VizdoomBasic-v1", algo="dqn", minutes=15.0, port=5595)
