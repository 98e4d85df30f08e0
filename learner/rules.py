"""The update rule for each algorithm (their math lives in a3c.losses)."""

from __future__ import annotations

from typing import Any

from a3c.config import TrainConfig
from learner.a3c import A2CRule, A3CRule
from learner.base import Rule
from learner.dqn import DQNRule, QLearnRule
from learner.ppo import PPORule


def make_rule(cfg: TrainConfig, model: Any, obs_space: Any, action_space: Any,
              frame_stack: int = 1) -> Rule:
    """The learner half of ``cfg.algo`` around ``model``."""
    match cfg.algo:
        case "a3c":
            return A3CRule(model, cfg)
        case "a2c":
            return A2CRule(model, cfg)
        case "ppo":
            return PPORule(model, cfg, obs_space)
        case "dqn":
            return DQNRule(model, cfg, obs_space, int(action_space.n), frame_stack)
        case "qlearn":
            return QLearnRule(model, cfg, obs_space, int(action_space.n))
    raise ValueError(f"unknown algorithm {cfg.algo!r}")
