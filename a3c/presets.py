"""Per-env hyperparameter presets, as rl-baselines3-zoo keeps them.

A preset sits between the dataclass defaults and the user's own settings:
defaults < preset for --env < --config file < flags. ``--no-preset`` skips it. The defaults
themselves are the A3C paper's; a preset records what was measured to work best for one env.
"""

from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, Any]] = {
    # Measured on 2 cores with `launch --workers 2` (scripts/bench_cartpole.py): 32 envs per
    # worker and short rollouts keep both cores busy; the paper's RMSProp (alpha 0.99, eps 0.1)
    # with a larger step suits the per-sample mean loss; no entropy bonus, since the stop rule
    # judges the stochastic training policy.
    "CartPole-v1": {"envs_per_worker": 32, "t_max": 5, "lr": 1e-2, "entropy_coef": 0.0,
                    "total_steps": 1_000_000},
}


def preset_for(env: str) -> dict[str, Any]:
    """The preset settings for ``env`` (empty when there is none)."""
    return dict(PRESETS.get(env, {}))
