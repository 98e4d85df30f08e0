#!/usr/bin/env python
"""Benchmark: A3C on MinAtar Breakout (``launch --workers 2``, the MinAtar preset: the small
CNN, 16 envs per worker), the return reached after 10 minutes on this machine.

    python scripts/bench_minatar.py [--minutes 10] [--env MinAtar/Breakout-v1]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import return_after_minutes  # noqa: E402

if __name__ == "__main__":
    return_after_minutes(__doc__, env="MinAtar/Breakout-v1", algo="a3c", minutes=10.0,
                         port=5592)
