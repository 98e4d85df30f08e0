#!/usr/bin/env python
"""Benchmark: DQN on the spread-trading env against the reference material's two baselines
(uniformly random actions; "if long, sell; if short, buy; if flat, random"), each evaluated
over 1000 trials of 100 steps, on the wavy signal and on the shipped CSV sample.

The agent trains with ``launch --workers 2 --algo dqn --env trading:spread`` (the trading
preset) for ``--minutes`` per data set, then acts greedily from its final checkpoint.

    python scripts/bench_trading.py [--minutes 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import launch  # noqa: E402

from a3c.acting.episodes import load_model  # noqa: E402
from envs import make_env  # noqa: E402
from envs.trading import evaluate_policy, flip_policy, random_policy  # noqa: E402

DATA = {
    "wavy": {"generator": "wavy", "trading_fee": 0.1},
    # the sample's products trade near 100: observing the pair spread keeps inputs near 0
    "csv": {"generator": "csv", "trading_fee": 0.01, "random_start": True,
            "observe": "spread"},
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=3.0)
    p.add_argument("--trials", type=int, default=1000)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--data", default="wavy,csv")
    a = p.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-trading-"))
    for name in a.data.split(","):
        kwargs = DATA[name]
        run = launch(root / name, "--workers", "2", "--algo", "dqn", "--env", "trading:spread",
                     "--env-kwargs", json.dumps(kwargs), "--seed", str(a.seed),
                     "--time-limit", str(a.minutes * 60), "--eval-episodes", "0",
                     "--bind", "tcp://127.0.0.1:5593", timeout=a.minutes * 60 + 300)
        model, _, _ = load_model(run.summary["checkpoint"])

        def agent(obs: np.ndarray, rng: np.random.Generator, model=model) -> int:
            with torch.no_grad():
                q, _, _ = model.step(torch.from_numpy(obs[None]), None)
            return int(q.argmax())

        env = make_env("trading:spread", training=False, **kwargs)
        results = {label: evaluate_policy(env, policy, a.trials, a.steps, seed=10_000)
                   for label, policy in (("dqn agent", agent), ("random", random_policy),
                                         ("flip rule", flip_policy))}
        print(f"{name}: {json.dumps(kwargs)}; trained {run.summary['env_steps']:,} env steps "
              f"in {run.summary['wall_s']:.0f} s")
        for label, totals in results.items():
            print(f"  {label:<10} mean reward per trial {statistics.fmean(totals):+8.3f} "
                  f"(std {statistics.pstdev(totals):.3f}, median {statistics.median(totals):+.3f})"
                  f" over {a.trials} trials of {a.steps} steps")
        base = max(statistics.fmean(results["random"]), statistics.fmean(results["flip rule"]))
        print(f"  agent - best baseline: {statistics.fmean(results['dqn agent']) - base:+.3f}")


if __name__ == "__main__":
    main()
