#!/usr/bin/env python
"""Benchmark: Super Mario Bros. 1-1 (``mario:SuperMarioBros-1-1-v0``, the HUD cropped off), A2C
with the pixel actor-critic preset (the A3C CNN, LSTM(256)) and Mario's (RIGHT_ONLY, gamma
0.9), or ``--algo ppo``: the return reached after 15 minutes on this machine, then the final
policy's episodes again with how many reach the flag (``flag_get``) and how far right they
get (``x_pos``, the flag is at about 3,160), against uniformly random play over the run's
action set.

    python scripts/bench_mario.py [--minutes 15] [--algo a2c|ppo] [-- more launch flags]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import return_after_minutes  # noqa: E402

if __name__ == "__main__":
    return_after_minutes(__doc__, env="mario:SuperMarioBros-1-1-v0", algo="a2c", minutes=15.0,
                         port=5596, eval_episodes=10, info_keys=("flag_get", "x_pos"))
