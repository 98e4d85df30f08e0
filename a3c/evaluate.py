"""Evaluating a policy: a fixed number of whole episodes over a vector env."""

from __future__ import annotations

from typing import Any

import numpy as np

from a3c.models import ActorCritic
from a3c.stepper import Stepper, sample_actions
from envs import make_vec_env

MAX_EVAL_ENVS = 32


def evaluate(model: ActorCritic, spec: str, episodes: int, *, seed: int,
             env_kwargs: dict[str, Any] | None = None, greedy: bool = False) -> list[float]:
    """Returns of ``episodes`` episodes, each env running its fixed share of them.

    Giving every env a quota (rather than keeping the first episodes to finish) avoids a
    bias toward short episodes.
    """
    if episodes <= 0:
        return []
    n = min(episodes, MAX_EVAL_ENVS)
    quota = np.array([episodes // n + (i < episodes % n) for i in range(n)])
    venv = make_vec_env(spec, n, env_kwargs)
    try:
        stepper = Stepper(venv, model, seed)
        counted = np.zeros(n, dtype=np.int64)
        returns: list[float] = []
        while (counted < quota).any():
            logits, _, next_state = stepper.policy()
            tr = stepper.advance(sample_actions(logits, greedy), next_state)
            for i, ret in zip(tr.ended, tr.ended_returns, strict=True):
                if counted[i] < quota[i]:
                    returns.append(float(ret))
                    counted[i] += 1
        return returns
    finally:
        venv.close()


def evaluate_checkpoint(path: str, episodes: int, *, seed: int, env: str | None = None,
                        greedy: bool = False) -> dict[str, Any]:
    """Load a checkpoint (weights only) and evaluate its policy; a JSON-able report."""
    import statistics

    import torch

    from a3c.checkpoint import load_checkpoint
    from a3c.config import train_config_from_dict
    from a3c.errors import UserError
    from a3c.models import build_model
    from envs import env_info

    torch.set_num_threads(1)
    loaded = load_checkpoint(path)
    ckpt, file = loaded.payload, loaded.path
    cfg = train_config_from_dict(ckpt["config"])
    spec = env or cfg.env
    info = env_info(spec, cfg.env_kwargs)
    model = build_model(info.observation_space, info.action_space, hidden=cfg.hidden,
                        lstm=cfg.lstm, lstm_size=cfg.lstm_size)
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as e:
        raise UserError(f"checkpoint {file} does not fit a model for {spec}: {e}") from None
    model.eval()
    returns = evaluate(model, spec, episodes, seed=seed, env_kwargs=cfg.env_kwargs,
                       greedy=greedy)
    return {"checkpoint": str(file), "env": spec, "algo": cfg.algo, "episodes": len(returns),
            "mean": statistics.fmean(returns),
            "std": statistics.pstdev(returns) if len(returns) > 1 else 0.0,
            "min": min(returns), "max": max(returns), "greedy": greedy}
