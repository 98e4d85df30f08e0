"""A worker's evaluation shares: the learner answers a payload with EVAL (a parameter
snapshot and a number of episodes) and the worker plays them in the evaluation env (no
training-only wrappers), with a model copy of its own, so its training model, envs and LSTM
state stay as they were (see learner/evaluation.py)."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from a3c.acting.episodes import evaluate_episodes
from a3c.config.schema import TrainConfig
from a3c.nn.models import Model, build_model
from a3c.nn.params import FlatParams
from a3c.wire.protocol import Episode, EvalRequest


class EvalPlayer:
    """Plays evaluation shares for one run."""

    def __init__(self, cfg: TrainConfig, obs_space: gym.Space, action_space: gym.Space):
        self.cfg = cfg
        self.spaces = (obs_space, action_space)
        self.model: Model | None = None
        self.flat: FlatParams | None = None

    def play(self, params: np.ndarray, request: EvalRequest,
             tick: Callable[[int], None]) -> list[Episode]:
        """``request.episodes`` episodes with ``params``."""
        if self.model is None:  # built on the first share
            self.model = build_model(self.cfg, *self.spaces)
            self.flat = FlatParams(self.model)
            self.model.eval()
        assert self.flat is not None
        self.flat.load(params)
        return evaluate_episodes(self.model, self.cfg.env, request.episodes, seed=request.seed,
                                 env_kwargs=self.cfg.env_kwargs, greedy=request.greedy,
                                 tick=tick)
