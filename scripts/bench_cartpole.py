#!/usr/bin/env python
"""Benchmark: time-to-solve CartPole-v1 for ``launch --workers 2`` with each algorithm
(a3c, a2c, ppo, dqn, impala, pg, each with its preset) against its stable-baselines3
counterpart with the rl-baselines3-zoo hyperparameters (a3c, a2c, impala and pg: SB3 A2C;
ppo: SB3 PPO; dqn: SB3 DQN).

Every candidate runs as its own command in this one run, on this machine, with the same stop
rule: the mean return of the last 20 training episodes >= 475. Reported per candidate (median
over seeds): wall-clock of the whole command (process start to exit, imports included),
training seconds, env steps to solve and env steps per second; then the ratios of ours to
each baseline, and per algorithm updates/s, bytes per update and the share of worker time
spent waiting on the wire. A separate throughput run measures A3C's env steps/s with learning
on but the stop rule off.

    pip install -e ".[bench]"
    python scripts/bench_cartpole.py --seeds 5             # everything (about 15 minutes)
    python scripts/bench_cartpole.py --algos a3c --seeds 5
    python scripts/bench_cartpole.py --algos a3c,ppo --seeds 3 \
        --plot docs/benchmarks/img/cartpole.png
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import plot_curves  # noqa: E402

TARGET = 475.0
WINDOW = 20


def sb3_child(algo: str, seed: int, budget: int) -> None:
    """Train one SB3 model until the stop rule; print one JSON line."""
    import torch

    torch.set_num_threads(1)
    from stable_baselines3 import A2C, DQN, PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    returns: list[float] = []
    curve: list[tuple[int, float]] = []  # (env steps, return) of each training episode

    class StopRule(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    returns.append(info["episode"]["r"])
                    curve.append((int(self.num_timesteps), float(info["episode"]["r"])))
            return not (len(returns) >= WINDOW and statistics.fmean(returns[-WINDOW:]) >= TARGET)

    if algo == "a2c":  # rl-baselines3-zoo hyperparams/a2c.yml, CartPole-v1
        env = make_vec_env("CartPole-v1", n_envs=8, seed=seed)
        model = A2C("MlpPolicy", env, ent_coef=0.0, seed=seed, device="cpu")
        total = 500_000
    elif algo == "ppo":  # hyperparams/ppo.yml, CartPole-v1 (lin_ schedules over 1e5 steps)
        env = make_vec_env("CartPole-v1", n_envs=8, seed=seed)
        model = PPO("MlpPolicy", env, n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98,
                    n_epochs=20, ent_coef=0.0, learning_rate=lambda f: 1e-3 * f,
                    clip_range=lambda f: 0.2 * f, seed=seed, device="cpu")
        total = 100_000
    else:  # hyperparams/dqn.yml, CartPole-v1 (one env)
        env = make_vec_env("CartPole-v1", n_envs=1, seed=seed)
        model = DQN("MlpPolicy", env, learning_rate=2.3e-3, batch_size=64, buffer_size=100_000,
                    learning_starts=1000, gamma=0.99, target_update_interval=10, train_freq=256,
                    gradient_steps=128, exploration_fraction=0.16, exploration_final_eps=0.04,
                    policy_kwargs={"net_arch": [256, 256]}, seed=seed, device="cpu")
        total = 50_000
    t0 = time.monotonic()
    model.learn(total_timesteps=total, callback=StopRule())
    wall = time.monotonic() - t0
    solved = len(returns) >= WINDOW and statistics.fmean(returns[-WINDOW:]) >= TARGET
    print(json.dumps({"env_steps": int(model.num_timesteps), "wall_s": wall, "solved": solved,
                      "curve": curve}))


def run_sb3(algo: str, seed: int, budget: int) -> dict:
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, __file__, "--child", algo, "--seed", str(seed),
                          "--budget", str(budget)], capture_output=True, text=True, check=True)
    cmd_s = time.monotonic() - t0
    result = json.loads(out.stdout.strip().splitlines()[-1])
    return {**result, "cmd_s": cmd_s}


def run_ours(algo: str, seed: int, extra: list[str], tmp: Path) -> dict:
    run_dir = tmp / f"{algo}-{seed}-{time.monotonic_ns()}"
    argv = ["launch", "--workers", "2", "--plain", "--algo", algo, "--seed", str(seed),
            "--run-dir", str(run_dir), "--bind", "tcp://127.0.0.1:*", *extra]
    t0 = time.monotonic()
    subprocess.run(argv, capture_output=True, text=True, check=True)
    cmd_s = time.monotonic() - t0
    s = json.loads((run_dir / "summary.json").read_text())
    with open(run_dir / "episodes.csv") as f:
        curve = [(int(r["env_steps"]), float(r["return"])) for r in csv.DictReader(f)]
    with open(run_dir / "metrics.csv") as f:
        rows = list(csv.DictReader(f))

    def col(name: str) -> float:
        vals = [float(r[name]) for r in rows if r[name]]
        return statistics.median(vals) if vals else float("nan")

    return {"env_steps": s["env_steps"], "wall_s": s["wall_s"], "solved": s["solved"],
            "cmd_s": cmd_s, "eval": s["eval_return_mean"], "curve": curve,
            "updates_per_s": s["updates"] / s["wall_s"],
            "bytes_per_update": col("transport/bytes_per_update"),
            "wait_frac": col("transport/worker_wait_frac")}


def plot(results: dict[str, list[dict]], path: str) -> None:
    """A PNG of every candidate's training return (the stop rule's running mean of the last
    WINDOW episodes) against env steps, one line per seed, ours beside SB3's."""
    seeds = len(next(iter(results.values())))
    plot_curves({name: [r["curve"] for r in rows] for name, rows in results.items()}, path,
                title=f"CartPole-v1, launch --workers 2 and stable-baselines3 (zoo settings), "
                      f"{seeds} seeds", target=TARGET, window=WINDOW)
    print(f"curves: {path}")


def median(rows: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in rows)


# SB3 has neither IMPALA nor REINFORCE: they are set beside its A2C, as A3C is
BASELINE = {"a3c": "sb3_a2c", "a2c": "sb3_a2c", "ppo": "sb3_ppo", "dqn": "sb3_dqn",
            "impala": "sb3_a2c", "pg": "sb3_a2c"}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--algos", default="a3c,a2c,ppo,dqn",
                   help="ours, each against its SB3 counterpart (a3c and a2c: SB3 A2C)")
    p.add_argument("--no-throughput", action="store_true", help="skip the throughput runs")
    p.add_argument("--extra", default="", help="extra flags for launch (one string)")
    p.add_argument("--throughput-steps", type=int, default=1_500_000)
    p.add_argument("--plot", default="", help="also write the learning curves to this PNG")
    p.add_argument("--child", choices=["a2c", "ppo", "dqn"], help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--budget", type=int, default=0, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        sb3_child(args.child, args.seed, args.budget)
        return
    algos = [a for a in args.algos.split(",") if a]
    names = [*algos, *dict.fromkeys(BASELINE[a] for a in algos)]
    results: dict[str, list[dict]] = {}
    tput: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(1, args.seeds + 1):
            for name in names:
                if name.startswith("sb3_"):
                    r = run_sb3(name[4:], seed, 0)
                else:
                    r = run_ours(name, seed, args.extra.split(), Path(tmp))
                results.setdefault(name, []).append(r)
                print(f"seed {seed} {name:8s} cmd {r['cmd_s']:6.2f}s  train {r['wall_s']:6.2f}s  "
                      f"steps {r['env_steps']:8d}  sps {r['env_steps'] / r['wall_s']:8.0f}  "
                      f"solved {r['solved']}", flush=True)
        if "a3c" in algos and not args.no_throughput:
            for seed in range(1, min(args.seeds, 3) + 1):
                r = run_ours("a3c", seed, args.extra.split() + [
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
    for algo in algos:
        base = BASELINE[algo]
        ours, theirs = results[algo], results[base]
        ratio = median(ours, "cmd_s") / median(theirs, "cmd_s")
        tratio = median(ours, "wall_s") / median(theirs, "wall_s")
        note = ""
        if not all(r["solved"] for r in theirs):
            note = (f"  ({base} met the rule in {sum(r['solved'] for r in theirs)}/{len(theirs)}"
                    f" runs: its times are its whole budget, so the ratio is an upper bound)")
        print(f"ratio {algo} / {base}: whole command {ratio:.2f}, training time {tratio:.2f}"
              f"{note}")
    for algo in algos:
        rows = results[algo]
        print(f"{algo}: updates/s {median(rows, 'updates_per_s'):.0f}, bytes per update "
              f"{median(rows, 'bytes_per_update'):.0f}, share of worker time waiting on the wire "
              f"{median(rows, 'wait_frac'):.3f}")
    if args.plot:
        plot(results, args.plot)
    if tput:
        print(f"a3c throughput (2 workers, learning, no stop rule): median "
              f"{statistics.median(tput):.0f} env steps/s")


if __name__ == "__main__":
    main()
