"""Evaluating a policy: a fixed number of whole episodes over a vector env."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from a3c.acting.stepper import Stepper
from a3c.config.settings import from_dict
from a3c.errors import UserError
from a3c.nn.models import Model, QTable, build_model
from a3c.runs.checkpoint import load_checkpoint
from a3c.runs.metrics import mean_std
from a3c.wire.protocol import Episode, success_rate
from envs import env_info, make_env, make_vec_env, one_per_process

MAX_EVAL_ENVS = 32


def evaluate_episodes(model: Model, spec: str, episodes: int, *, seed: int,
                      env_kwargs: dict[str, Any] | None = None, greedy: bool = False,
                      tick: Callable[[int], None] | None = None) -> list[Episode]:
    """``episodes`` episodes (return, length, success) in the evaluation env (no training-only
    wrappers), each env running its fixed share of them; ``tick(done)`` runs after every step.

    Giving every env a quota (rather than keeping the first episodes to finish) avoids a
    bias toward short episodes.
    """
    if episodes <= 0:
        return []
    greedy = greedy or model.greedy_only  # action values: act on the best one

    n = min(episodes, MAX_EVAL_ENVS)
    if one_per_process(spec, env_kwargs):
        n = min(n, 4)  # one process per env
    quota = np.array([episodes // n + (i < episodes % n) for i in range(n)])
    venv = make_vec_env(spec, n, env_kwargs, training=False)
    try:
        # actions sampled from a generator of the evaluation's own seed: the same episodes
        # for the same parameters and seed, and the caller's (a training worker's) stream
        # untouched
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            return _play(Stepper(venv, model, seed), quota, greedy, tick)
    finally:
        venv.close()


def _play(stepper: Stepper, quota: np.ndarray, greedy: bool,
          tick: Callable[[int], None] | None) -> list[Episode]:
    counted = np.zeros(len(quota), dtype=np.int64)
    out: list[Episode] = []
    while (counted < quota).any():
        scores, _, next_state = stepper.policy()
        tr = stepper.advance(stepper.act(scores, greedy), next_state)
        for i, ep in tr.episodes:
            if counted[i] < quota[i]:
                out.append(ep)
                counted[i] += 1
        if tick is not None:
            tick(len(out))
    return out


def load_model(path: str, env: str | None = None) -> tuple[Model, Any, str]:
    """The model of a checkpoint (weights only), its TrainConfig and the file read."""

    torch.set_num_threads(1)
    loaded = load_checkpoint(path)
    ckpt, file = loaded.payload, loaded.path
    cfg = from_dict(ckpt["config"])
    spec = env or cfg.env
    info = env_info(spec, cfg.env_kwargs)
    if spec != cfg.env:  # another env: it must have the spaces the model was built for
        own = env_info(cfg.env, cfg.env_kwargs)
        if (str(own.observation_space), str(own.action_space)) != (
                str(info.observation_space), str(info.action_space)):
            raise UserError(f"checkpoint {file} was trained on {cfg.env}, whose spaces differ "
                            f"from {spec}'s: observations {_space(own.observation_space)} vs "
                            f"{_space(info.observation_space)}, actions "
                            f"{_space(own.action_space)} vs {_space(info.action_space)}")
    model = build_model(cfg, info.observation_space, info.action_space)
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as e:
        raise UserError(f"checkpoint {file} does not fit a model for {spec}: {e}") from None
    model.eval()
    return model, cfg, str(file)


def _space(space: Any) -> str:
    """A space in a few characters: Box(4,) float32, Discrete(2)."""
    shape, dtype = getattr(space, "shape", None), getattr(space, "dtype", None)
    if type(space).__name__ == "Box" and shape is not None:
        return f"Box{tuple(shape)} {dtype}"
    return str(space)


def evaluate_checkpoint(path: str, episodes: int, *, seed: int, env: str | None = None,
                        greedy: bool = False, show_table: bool = False) -> dict[str, Any]:
    """Load a checkpoint (weights only) and evaluate its policy; a JSON-able report."""


    model, cfg, file = load_model(path, env)
    spec = env or cfg.env
    greedy = greedy or model.greedy_only  # dqn and qlearn act on their best action
    played = evaluate_episodes(model, spec, episodes, seed=seed, env_kwargs=cfg.env_kwargs,
                               greedy=greedy)
    returns = [ep.ret for ep in played]
    table = None
    if show_table:
        if not isinstance(model, QTable):
            raise UserError("--show-table needs a qlearn checkpoint")
        table = table_report(model.table.detach().numpy(), spec, cfg.env_kwargs)
    return {"checkpoint": str(file), "env": spec, "algo": cfg.algo, "episodes": len(returns),
            "table": table,
            "mean": mean_std(returns)[0], "std": mean_std(returns)[1],
            "min": min(returns), "max": max(returns), "greedy": greedy,
            "success_rate": success_rate(played)}


ARROWS = "\u2190\u2193\u2192\u2191"  # FrozenLake's actions: left, down, right, up


def table_report(table: np.ndarray, spec: str, env_kwargs: dict[str, Any] | None = None) -> str:
    """A Q table as text, and for grid maps (FrozenLake) the greedy policy as arrows."""

    env = make_env(spec, **(env_kwargs or {}))
    desc = getattr(env.unwrapped, "desc", None)
    env.close()
    grid = desc is not None and table.shape[1] == 4
    # the actions' names: FrozenLake's arrows, else their numbers
    names = list(ARROWS) if grid else [str(a) for a in range(table.shape[1])]
    lines = ["Q table (rows: states, columns: actions)",
             "state " + "  ".join(f"{n:>8}" for n in names)]
    for s, row in enumerate(table):
        lines.append(f"{s:5d} " + "  ".join(f"{q:8.4f}" for q in row))
    if grid and desc is not None:
        lines.append("greedy policy (H hole, G goal)")
        cols = desc.shape[1]
        for r, row in enumerate(desc):
            cells = []
            for c, ch in enumerate(row):
                ch = ch.decode() if isinstance(ch, bytes) else str(ch)
                s = r * cols + c
                cells.append(ch if ch in "HG" else ARROWS[int(np.argmax(table[s]))])
            lines.append(" ".join(cells))
    return "\n".join(lines)
