#!/usr/bin/env python
"""Benchmark: a stable-retro game, by default Airstriker-Genesis (its ROM ships with
stable-retro), A2C with the pixel actor-critic preset (the A3C CNN, LSTM(256); one emulator
process per env copy), the return reached after 10 minutes on this machine against uniformly
random play. ``--env retro:SonicTheHedgehog-Genesis-v0`` once its ROM is imported.

    python scripts/bench_retro.py [--minutes 10] [--env retro:Airstriker-Genesis-v0]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import return_after_minutes  # noqa: E402

if __name__ == "__main__":
    return_after_minutes(__doc__, env="retro:Airstriker-Genesis-v0", algo="a2c", minutes=10.0,
                         port=5597, eval_episodes=10)
