#!/usr/bin/env python
"""Benchmark: time-to-solve CartPole-v1 for ``launch --workers 2`` (A3C) against
stable-baselines3 A2C and PPO with the rl-baselines3-zoo hyperparameters.

Every candidate runs as its own command in this one run, on this machine, with the same stop
rule: the mean return of the last 20 training episodes >= 475. Reported per candidate (median
over seeds): wall-clock of the whole command (process start to exit, imports included),
training seconds, env steps to solve and env steps per second; then the ratios of A3C to
each baseline. A separate throughput run measures A3C's env steps/s with learning on but the
stop rule off (--total-steps budget only).

    pip install -e ".[bench]"
    python scripts/bench_cartpole.py --seeds 5
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET = 475.0
WINDOW = 20


def sb3_child(algo: str, seed: int, budget: int) -> None:
    """Train one SB3 model until the stop rule; print one JSON line."""
    import torch

    torch.set_num_threads(1)
    from stable_baselines3 import A2C, PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    returns: list[float] = []

    class StopRule(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    returns.append(info["episode"]["r"])
            return not (len(returns) >= WINDOW and statistics.fmean(returns[-WINDOW:]) >= TARGET)

    env = make_vec_env("CartPole-v1", n_envs=8, seed=seed)
    if algo == "a2c":  # rl-baselines3-zoo hyperparams/a2c.yml, CartPole-v1
        model = A2C("MlpPolicy", env, ent_coef=0.0, seed=seed, device="cpu")
        total = 500_000
    else:  # rl-baselines3-zoo hyperparams/ppo.yml, CartPole-v1 (lin_ schedules over 1e5 steps)
        model = PPO("MlpPolicy", env, n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98,
                    n_epochs=20, ent_coef=0.0, learning_rate=lambda f: 1e-3 * f,
                    clip_range=lambda f: 0.2 * f, seed=seed, device="cpu")
        total = 100_000
    t0 = time.monotonic()
    model.learn(total_timesteps=max(total, budget) if algo == "a2c" else total,
                callback=StopRule())
    wall = time.monotonic() - t0
    solved = len(returns) >= WINDOW and statistics.fmean(returns[-WINDOW:]) >= TARGET
    print(json.dumps({"env_steps": int(model.num_timesteps), "wall_s": wall, "solved": solved}))


def run_sb3(algo: str, seed: int, budget: int) -> dict:
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, __file__, "--child", algo, "--seed", str(seed),
                          "--budget", str(budget)], capture_output=True, text=True, check=True)
    cmd_s = time.monotonic() - t0
    result = json.loads(out.stdout.strip().splitlines()[-1])
    return {**result, "cmd_s": cmd_s}


def run_a3c(seed: int, extra: list[str], tmp: Path) -> dict:
    run_dir = tmp / f"a3c-{seed}-{time.monotonic_ns()}"
    argv = ["launch", "--workers", "2", "--plain", "--seed", str(seed), "--run-dir", str(run_dir),
            "--bind", "tcp://127.0.0.1:*", *extra]
    t0 = time.monotonic()
    subprocess.run(argv, capture_output=True, text=True, check=True)
    cmd_s = time.monotonic() - t0
    s = json.loads((run_dir / "summary.json").read_text())
    with open(run_dir / "metrics.csv") as f:
        rows = list(csv.DictReader(f))

    def col(name: str) -> float:
        vals = [float(r[name]) for r in rows if r[name]]
        return statistics.median(vals) if vals else float("nan")

    return {"env_steps": s["env_steps"], "wall_s": s["wall_s"], "solved": s["solved"],
            "cmd_s": cmd_s, "eval": s["eval_return_mean"],
            "updates_per_s": s["updates"] / s["wall_s"],
            "bytes_per_update": col("transport/bytes_per_update"),
            "wait_frac": col("transport/worker_wait_frac")}


def median(rows: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--only", default="a3c,sb3_a2c,sb3_ppo,throughput")
    p.add_argument("--a3c-args", default="", help="extra flags for launch (one string)")
    p.add_argument("--budget", type=int, default=2_000_000, help="env step budget per run")
    p.add_argument("--throughput-steps", type=int, default=1_500_000)
    p.add_argument("--child", choices=["a2c", "ppo"], help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        sb3_child(args.child, args.seed, args.budget)
        return
    only = set(args.only.split(","))
    extra = args.a3c_args.split() + ["--total-steps", str(args.budget)]
    results: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(1, args.seeds + 1):
            for name in ("a3c", "sb3_a2c", "sb3_ppo"):
                if name not in only:
                    continue
                if name == "a3c":
                    r = run_a3c(seed, extra, Path(tmp))
                else:
                    r = run_sb3(name[4:], seed, args.budget)
                results.setdefault(name, []).append(r)
                print(f"seed {seed} {name:8s} cmd {r['cmd_s']:6.2f}s  train {r['wall_s']:6.2f}s  "
                      f"steps {r['env_steps']:8d}  sps {r['env_steps'] / r['wall_s']:8.0f}  "
                      f"solved {r['solved']}", flush=True)
        if "throughput" in only:
            tput = []
            for seed in range(1, min(args.seeds, 3) + 1):
                r = run_a3c(seed, args.a3c_args.split() + [
                    "--target-return", "none", "--total-steps", str(args.throughput_steps),
                    "--eval-episodes", "0"], Path(tmp))
                tput.append(r["env_steps"] / r["wall_s"])
                print(f"seed {seed} a3c throughput {tput[-1]:.0f} env steps/s", flush=True)
    print()
    print(f"CartPole-v1, stop rule: mean of last {WINDOW} training episodes >= {TARGET}; "
          f"median of {args.seeds} seeds; {os.cpu_count()} cores")
    print(f"{'candidate':10s} {'cmd s':>8s} {'train s':>8s} {'env steps':>10s} {'steps/s':>9s}"
          f" {'solved':>7s}")
    for name, rows in results.items():
        sps = statistics.median(r["env_steps"] / r["wall_s"] for r in rows)
        print(f"{name:10s} {median(rows, 'cmd_s'):8.2f} {median(rows, 'wall_s'):8.2f} "
              f"{median(rows, 'env_steps'):10.0f} {sps:9.0f} "
              f"{sum(r['solved'] for r in rows)}/{len(rows)}")
    if "a3c" in results:
        for base in ("sb3_a2c", "sb3_ppo"):
            if base in results:
                ratio = median(results["a3c"], "cmd_s") / median(results[base], "cmd_s")
                tratio = median(results["a3c"], "wall_s") / median(results[base], "wall_s")
                print(f"ratio a3c / {base}: whole command {ratio:.2f}, training time {tratio:.2f}")
    if "a3c" in results:
        rows = results["a3c"]
        print(f"a3c: updates/s {median(rows, 'updates_per_s'):.0f}, bytes per update "
              f"{median(rows, 'bytes_per_update'):.0f}, share of worker time waiting on the wire "
              f"{median(rows, 'wait_frac'):.3f}")
    if "throughput" in only:
        print(f"a3c throughput (2 workers, learning, no stop rule): median "
              f"{statistics.median(tput):.0f} env steps/s")


if __name__ == "__main__":
    main()
