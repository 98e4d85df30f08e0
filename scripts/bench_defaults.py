#!/usr/bin/env python
"""Benchmark: do the defaults learn on problems nobody tuned them for?

Every algorithm on every task of the suite it accepts, with no preset (``--no-preset``) and no
flag but the env, the algorithm, a target and a budget (and ``--lstm`` for the memory tasks,
which need it), each run as ``launch --workers 2`` would run it, and by default again with
the baseline, ``--defaults a3c-paper`` (the A3C paper's settings), in the same run. Prints one
row per run (solved, env steps, seconds of training, the final window of training returns)
and, per algorithm, how many tasks each solved. Launch flags after ``--`` go to every run.

The suite: CartPole-v1, Acrobot-v1, LunarLander-v3 (box2d extra), FrozenLake-v1 (not slippery
and slippery), Pendulum-v1, MountainCarContinuous-v0, three memory tasks (tests/memory_env.py:
Recall, TMaze, Count, with ``--lstm``) and a pixel toy (tests/dot_env.py). The budgets are env
steps, with a time cap as a guard; a run that ends unsolved counts as not solved.

    python scripts/bench_defaults.py                     # about two hours on 2 cores
    python scripts/bench_defaults.py --baseline none     # the measured defaults only, 40 min
    python scripts/bench_defaults.py --tasks recall,tmaze --algos a3c,ppo -- --gamma 0.9
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import launch  # noqa: E402

AC = ("a3c", "a2c", "ppo", "impala", "pg")
DISCRETE = (*AC, "dqn")
RECURRENT = ("a3c", "a2c", "ppo", "impala")


@dataclass(frozen=True)
class Task:
    name: str
    env: str
    target: float
    steps: int  # env step budget
    seconds: float  # time cap (a guard; the budget is the steps)
    algos: tuple[str, ...]
    window: int = 20
    kwargs: str = ""  # --env-kwargs JSON
    lstm: bool = False


TASKS = (
    Task("cartpole", "CartPole-v1", 475, 500_000, 90, DISCRETE),
    Task("acrobot", "Acrobot-v1", -100, 500_000, 90, DISCRETE),
    Task("lunarlander", "LunarLander-v3", 200, 1_000_000, 180, DISCRETE),
    Task("frozenlake", "FrozenLake-v1", 0.9, 100_000, 45, (*DISCRETE, "qlearn"), window=100,
         kwargs='{"is_slippery": false}'),
    Task("frozenlake-slippery", "FrozenLake-v1", 0.7, 300_000, 60, (*DISCRETE, "qlearn"),
         window=100, kwargs='{"is_slippery": true}'),
    Task("pendulum", "Pendulum-v1", -200, 1_000_000, 120, AC),
    Task("mountaincar-continuous", "MountainCarContinuous-v0", 90, 500_000, 90, AC),
    Task("recall", "tests.memory_env:Recall", 0.9, 500_000, 60, RECURRENT, window=100,
         lstm=True),
    Task("tmaze", "tests.memory_env:TMaze", 0.9, 500_000, 60, RECURRENT, window=100, lstm=True),
    Task("count", "tests.memory_env:Count", 0.9, 500_000, 60, RECURRENT, window=100, lstm=True),
    Task("dot", "tests.dot_env:Dot", 18, 200_000, 90, DISCRETE),
)


def run_one(task: Task, algo: str, seed: int, extra: list[str]) -> dict:
    run_dir = Path(tempfile.mkdtemp(prefix="bench-defaults-")) / "run"
    args = ["--workers", "2", "--no-preset", "--env", task.env, "--algo", algo,
            "--seed", str(seed), "--target-return", str(task.target),
            "--target-window", str(task.window), "--total-steps", str(task.steps),
            "--time-limit", str(task.seconds), "--eval-episodes", "0",
            "--bind", "tcp://127.0.0.1:*"]
    if task.kwargs:
        args += ["--env-kwargs", task.kwargs]
    if task.lstm:
        args.append("--lstm")
    try:
        run = launch(run_dir, *args, *extra, timeout=task.seconds + 300)
    except RuntimeError as e:
        last = str(e).strip().splitlines()[-1:]
        return {"task": task.name, "algo": algo, "seed": seed, "solved": False,
                "error": last[0] if last else "failed"}
    s = run.summary
    return {"task": task.name, "algo": algo, "seed": seed, "solved": bool(s["solved"]),
            "env_steps": s["env_steps"], "seconds": s["wall_s"],
            "window": s.get("return_window"), "run_dir": str(run_dir)}


def show(r: dict) -> str:
    if "error" in r:
        return f"error: {r['error']}"
    window = "-" if r["window"] is None else f"{r['window']:.2f}"
    return (f"{'yes' if r['solved'] else 'no':<7}{r['env_steps']:>11,}{r['seconds']:>9.1f}"
            f"{window:>10}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", default=",".join(t.name for t in TASKS))
    p.add_argument("--algos", default="a3c,a2c,ppo,impala,pg,dqn,qlearn")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--baseline", default="a3c-paper",
                   help="also run every cell with --defaults BASELINE, in this same run, and "
                        "compare ('none': skip it, halving the time)")
    p.add_argument("--json", default="", help="also write every row to this file")
    p.add_argument("extra", nargs="*", help="launch flags for every run, after --")
    a = p.parse_args()
    by_name = {t.name: t for t in TASKS}
    unknown = [n for n in a.tasks.split(",") if n not in by_name]
    if unknown:
        p.error(f"unknown tasks {unknown}; the suite: {', '.join(by_name)}")
    algos = a.algos.split(",")
    kinds = ["measured"] + ([] if a.baseline == "none" else [a.baseline])
    rows = []
    print(f"{'task':<24}{'algo':<8}{'seed':>5}  {'defaults':<11}{'solved':<7}{'env steps':>11}"
          f"{'seconds':>9}{'window':>10}", flush=True)
    for name in a.tasks.split(","):
        task = by_name[name]
        for algo in (x for x in algos if x in task.algos):
            for seed in range(1, a.seeds + 1):
                for kind in kinds:
                    flags = [*a.extra] if kind == "measured" else ["--defaults", kind, *a.extra]
                    r = {**run_one(task, algo, seed, flags), "defaults": kind}
                    rows.append(r)
                    print(f"{task.name:<24}{algo:<8}{seed:>5}  {kind:<11}{show(r)}", flush=True)
                    if a.json:
                        Path(a.json).write_text(json.dumps(rows, indent=1))
    print("\nsolved per algorithm (tasks it accepts; median seconds of the solved runs):")
    for algo in [*algos, None]:
        parts = []
        for kind in kinds:
            mine = [r for r in rows if r["defaults"] == kind and algo in (None, r["algo"])]
            if not mine:
                continue
            solved = [r for r in mine if r["solved"]]
            secs = statistics.median(r["seconds"] for r in solved) if solved else 0.0
            parts.append(f"{kind} {len(solved)} of {len(mine)} ({secs:.1f} s)")
        if parts:
            print(f"  {algo or 'all':<8}" + "; ".join(parts))
    if len(kinds) == 2:
        ours, base = ([r for r in rows if r["defaults"] == k and r["solved"]] for k in kinds)
        print(f"  solved, measured against {kinds[1]} in this run: {len(ours)} against "
              f"{len(base)}" + (f" ({len(ours) / len(base):.1f}x)" if base else ""))


if __name__ == "__main__":
    main()
