#!/usr/bin/env python
"""Benchmark: the standard suite with defaults only, ours against stable-baselines3's defaults.

Each cell is one algorithm on one env for a fixed env-step budget, 3 seeds (``--seeds``), in
this one run: ours as ``launch --workers 2 --no-preset`` runs it (no tuning flag: the env, the
algorithm, the seed, the budget; ``--lstm`` on the memory tasks), against stable-baselines3's
``PPO("MlpPolicy", env)``, ``A2C(...)`` and, on discrete actions, ``DQN(...)`` with every
setting left at SB3's default (one env, as ``PPO("MlpPolicy", "CartPole-v1")`` makes; on the
memory tasks sb3-contrib's ``RecurrentPPO("MlpLstmPolicy", env)`` too, when installed).

Reported per cell: the final evaluation over 20 episodes in both modes, each side's trained
policy evaluated as the other side evaluates by default: actions sampled (ours: the run's final
evaluation, as its summary has it; SB3: ``evaluate_policy(deterministic=False)``) and greedy,
the most likely action or a Gaussian's mean (ours: ``a3c eval --greedy`` on the run's final
checkpoint; SB3: ``evaluate_policy``'s default); mean +/- std over the seeds, training env
steps/s and training seconds (medians over the seeds). Per env and mode: the best of ours
against the best of SB3's, "met" when ours is at least SB3's evaluation in the same mode and its
training seconds at most 0.5x SB3's; the env is met when both modes are. ``--markdown`` prints
that table as the README has it.

SB3 keeps torch's default thread count (2 here), as a user would run it; ours one thread per
process. Where SB3 would take more than 20 minutes a cell here (MuJoCo), use ``--sb3-seeds 1``
for those envs (ours keeps ``--seeds``; a one-seed cell is shown as such, not as +/- 0) and
quote the published figures (the README does).

    pip install -e ".[bench,box2d,mujoco,minatar]"
    python scripts/bench_suite.py --quick --only CartPole-v1,Acrobot-v1      # about 15 minutes
    python scripts/bench_suite.py --only LunarLander-v3 --ours ppo,a3c --sb3 ppo
    python scripts/bench_suite.py --json suite.json --markdown               # many hours

Our runs' folders (metrics.csv, episodes.csv, checkpoints) are removed once read; ``--keep
DIR`` keeps each as DIR/ENV-ALGO-seedN, and the JSON names it, for per-seed curves.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import ROOT, launch  # noqa: E402

EVAL_EPISODES = 20
MODES = ("greedy", "sampled")  # how a policy acts in the evaluation (SB3's default first)
OURS_DISCRETE = ("a3c", "a2c", "ppo", "impala", "dqn")
OURS_CONTINUOUS = ("a3c", "a2c", "ppo", "impala")
OURS_MEMORY = ("a3c", "a2c", "ppo", "impala")


@dataclass(frozen=True)
class Env:
    env: str
    steps: int  # env steps (MinAtar: frames, one per step)
    discrete: bool
    memory: bool = False  # ours with --lstm; SB3's memoryless defaults and RecurrentPPO

    @property
    def ours(self) -> tuple[str, ...]:
        return OURS_MEMORY if self.memory else OURS_DISCRETE if self.discrete \
            else OURS_CONTINUOUS

    @property
    def sb3(self) -> tuple[str, ...]:
        return (("ppo", "a2c", "dqn") if self.discrete else ("ppo", "a2c")) \
            + (("recurrentppo",) if self.memory else ())


SUITE = (
    Env("CartPole-v1", 200_000, True),
    Env("Acrobot-v1", 200_000, True),
    Env("LunarLander-v3", 1_000_000, True),
    Env("MountainCar-v0", 1_000_000, True),
    Env("Pendulum-v1", 300_000, False),
    Env("LunarLanderContinuous-v3", 1_000_000, False),
    Env("BipedalWalker-v3", 2_000_000, False),
    Env("HalfCheetah-v5", 1_000_000, False),
    Env("Hopper-v5", 1_000_000, False),
    Env("MinAtar/Breakout-v1", 5_000_000, True),
    Env("tests.memory_env:Recall", 500_000, True, memory=True),
    Env("tests.memory_env:TMaze", 500_000, True, memory=True),
    Env("tests.memory_env:Count", 500_000, True, memory=True),
)


def sb3_child(algo: str, spec: str, seed: int, steps: int) -> None:
    """Train one SB3 model with its defaults on ``spec``; print one JSON line."""
    sys.path.insert(0, str(ROOT))
    import numpy as np
    from stable_baselines3 import A2C, DQN, PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from envs import make_env

    classes = {"ppo": PPO, "a2c": A2C, "dqn": DQN}
    policy = "MlpPolicy"
    if algo == "recurrentppo":
        from sb3_contrib import RecurrentPPO

        classes["recurrentppo"], policy = RecurrentPPO, "MlpLstmPolicy"
    env = Monitor(make_env(spec, training=False))
    t0 = time.monotonic()
    model = classes[algo](policy, env, seed=seed, verbose=0)
    model.learn(total_timesteps=steps)
    train_s = time.monotonic() - t0
    eval_env = Monitor(make_env(spec, training=False))
    evals = {}
    for mode in MODES:
        eval_env.reset(seed=seed + 10_000)
        rewards, _ = evaluate_policy(model, eval_env, n_eval_episodes=EVAL_EPISODES,
                                     deterministic=mode == "greedy", return_episode_rewards=True)
        evals[mode] = float(np.mean(rewards))
    print(json.dumps({**evals, "train_s": train_s, "sps": steps / max(train_s, 1e-9)}),
          flush=True)


def run_sb3(algo: str, e: Env, seed: int, steps: int) -> dict:
    cmd = [sys.executable, __file__, "--sb3-child", algo, e.env, str(seed), str(steps)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr.strip().splitlines() or ["failed"])[-1]
        return {"error": tail}
    return json.loads(lines[-1])


def kept_name(env: str, algo: str, seed: int) -> str:
    """A kept run's folder name: ``tests.memory_env:Recall``, ppo, 1 -> ``Recall-ppo-seed1``."""
    return f"{re.sub(r'[^A-Za-z0-9._-]+', '_', env.split(':')[-1])}-{algo}-seed{seed}"


def run_ours(algo: str, e: Env, seed: int, steps: int, extra: list[str],
             keep: Path | None = None) -> dict:
    """One seed of ours: its evaluations and times. Its run folder is removed once read,
    or kept under ``keep`` (and named in the result)."""
    if keep is not None:
        return _run_ours(algo, e, seed, steps, extra, keep / kept_name(e.env, algo, seed))
    tmp = Path(tempfile.mkdtemp(prefix="bench-suite-"))
    try:
        result = _run_ours(algo, e, seed, steps, extra, tmp / "run")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    result.pop("run_dir", None)  # gone
    return result


def _run_ours(algo: str, e: Env, seed: int, steps: int, extra: list[str],
              run_dir: Path) -> dict:
    args = ["--workers", "2", "--no-preset", "--env", e.env, "--algo", algo,
            "--seed", str(seed), "--total-steps", str(steps), "--target-return", "none",
            "--eval-episodes", str(EVAL_EPISODES), "--bind", "tcp://127.0.0.1:*"]
    if e.memory:
        args.append("--lstm")
    try:
        run = launch(run_dir, *args, *extra, timeout=6 * 3600)
    except RuntimeError as err:
        last = str(err).strip().splitlines()[-1:]
        return {"error": last[0] if last else "failed"}
    s = run.summary
    if s.get("eval_return_mean") is None:
        return {"error": f"no final evaluation ({s.get('stop_reason')})"}
    # a failed greedy evaluation is a failed seed, not the end of the suite
    cmd = [sys.executable, "-m", "a3c.app.cli", "eval", "--checkpoint", str(run_dir), "--greedy",
           "--episodes", str(EVAL_EPISODES), "--seed", str(seed + 10_000), "--json"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=3600)
    except subprocess.TimeoutExpired:
        return {"error": "a3c eval --greedy timed out"}
    try:
        greedy = float(json.loads(proc.stdout.splitlines()[-1])["mean"])
    except (IndexError, KeyError, ValueError):
        return {"error": "a3c eval --greedy: "
                + (proc.stderr.strip().splitlines() or ["no result"])[-1]}
    return {"sampled": float(s["eval_return_mean"]), "greedy": greedy,
            "train_s": float(s["wall_s"]),
            "sps": s["env_steps"] / max(float(s["wall_s"]), 1e-9), "run_dir": str(run_dir)}


@dataclass
class Cell:
    env: str
    who: str  # "ours" or "sb3"
    algo: str
    results: list[dict]

    def ok(self) -> list[dict]:
        return [r for r in self.results if "error" not in r]

    def mean_std(self, mode: str) -> tuple[float, float]:
        evals = [r[mode] for r in self.ok()]
        if not evals:
            return math.nan, math.nan
        return statistics.fmean(evals), statistics.pstdev(evals)

    def median(self, key: str) -> float:
        values = [r[key] for r in self.ok()]
        return statistics.median(values) if values else math.nan

    def line(self) -> str:
        errors = [r["error"] for r in self.results if "error" in r]
        name = f"{'ours' if self.who == 'ours' else 'SB3'} {self.algo}"
        evals = "".join(f"{m:>9.2f} +/- {s:<8.2f}"
                        for m, s in (self.mean_std(mode) for mode in MODES))
        return (f"{self.env:<26}{name:<18}{evals}{self.median('sps'):>9,.0f}"
                f"{self.median('train_s'):>9.1f}"
                + (f"   {len(errors)} failed: {errors[-1]}" if errors else ""))


def best(cells: list[Cell], mode: str) -> Cell | None:
    scored = [c for c in cells if c.ok()]
    return max(scored, key=lambda c: c.mean_std(mode)[0]) if scored else None


def verdicts(cells: list[Cell], envs: list[Env], quick: bool) -> list[dict]:
    """Per env, per mode: the best of ours against the best of SB3's in that mode."""
    out = []
    for e in envs:
        row: dict = {"env": e.env, "steps": e.steps // 2 if quick else e.steps}
        for mode in MODES:
            ours = best([c for c in cells if c.env == e.env and c.who == "ours"], mode)
            sb3 = best([c for c in cells if c.env == e.env and c.who == "sb3"], mode)
            if ours is None or sb3 is None:
                break
            om, osd = ours.mean_std(mode)
            sm, ssd = sb3.mean_std(mode)
            ratio = ours.median("train_s") / sb3.median("train_s")
            row[mode] = {"ours": ours.algo, "ours_eval": om, "ours_std": osd,
                         "sb3": sb3.algo, "sb3_eval": sm, "sb3_std": ssd,
                         "wall_ratio": ratio, "met": om >= sm and ratio <= 0.5,
                         "ours_seeds": len(ours.ok()), "sb3_seeds": len(sb3.ok())}
        else:
            row["met"] = all(row[mode]["met"] for mode in MODES)
            out.append(row)
    return out


def markdown(rows: list[dict]) -> str:
    lines = ["| env | env steps | ours (best, defaults): greedy; sampled | SB3 defaults (best): "
             "greedy; sampled | our training time / SB3's | met: greedy; sampled |",
             "|---|---:|---|---|---:|---|"]
    def cell(v: dict, who: str) -> str:
        spread = f"+/- {v[who + '_std']:.1f}" if v[who + "_seeds"] > 1 else "(1 seed)"
        return f"{v[who]} {v[who + '_eval']:.1f} {spread}"

    for r in rows:
        g, s = r["greedy"], r["sampled"]
        ratios = sorted({f"{g['wall_ratio']:.2f}x", f"{s['wall_ratio']:.2f}x"})
        lines.append(
            f"| {r['env']} | {r['steps']:,} | {cell(g, 'ours')}; {cell(s, 'ours')} | "
            f"{cell(g, 'sb3')}; {cell(s, 'sb3')} | {', '.join(ratios)} | "
            f"{'yes' if g['met'] else 'no'}; {'yes' if s['met'] else 'no'} |")
    return "\n".join(lines)


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--sb3-child":
        algo, spec, seed, steps = sys.argv[2:6]
        sb3_child(algo, spec, int(seed), int(steps))
        return
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", default="", help="comma list of env ids (default: the suite)")
    p.add_argument("--ours", default=",".join(OURS_DISCRETE),
                   help="our algorithms to run (each where the env accepts it)")
    p.add_argument("--sb3", default="ppo,a2c,dqn,recurrentppo",
                   help="SB3's algorithms to run ('none': ours only)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--sb3-seeds", type=int, default=0,
                   help="seeds of SB3's cells (default: --seeds; 1 where a cell takes > 20 min)")
    p.add_argument("--quick", action="store_true", help="one seed, half the budgets")
    p.add_argument("--json", default="", help="also write every result to this file")
    p.add_argument("--markdown", action="store_true", help="print the README's table")
    p.add_argument("--keep", default="",
                   help="keep each of our runs' folders under this new or empty folder, as "
                        "ENV-ALGO-seedN (default: each is removed once its results are read)")
    p.add_argument("extra", nargs="*", help="launch flags for each of our runs, after --")
    a = p.parse_args()
    by_id = {e.env: e for e in SUITE}
    names = [n for n in a.only.split(",") if n] or list(by_id)
    unknown = [n for n in names if n not in by_id]
    if unknown:
        p.error(f"unknown envs {unknown}; the suite: {', '.join(by_id)}")
    seeds = 1 if a.quick else a.seeds
    sb3_seeds = 1 if a.quick else a.sb3_seeds or a.seeds
    ours = [x for x in a.ours.split(",") if x]
    sb3 = [] if a.sb3 == "none" else [x for x in a.sb3.split(",") if x]
    envs = [by_id[n] for n in names]
    keep = Path(a.keep) if a.keep else None
    if keep is not None:
        if keep.exists() and (not keep.is_dir() or any(keep.iterdir())):
            p.error(f"--keep {keep}: not an empty folder (a kept run folder is never reused)")
        keep.mkdir(parents=True, exist_ok=True)
    cells: list[Cell] = []
    print(f"{'env':<26}{'algorithm':<18}{'greedy (seeds)':>20}{'sampled (seeds)':>20}"
          f"{'steps/s':>9}{'train s':>9}", flush=True)
    for e in envs:
        steps = e.steps // 2 if a.quick else e.steps
        plan = [("ours", x) for x in e.ours if x in ours] + \
               [("sb3", x) for x in e.sb3 if x in sb3]
        for who, algo in plan:
            cell = Cell(e.env, who, algo, [])
            for seed in range(1, (seeds if who == "ours" else sb3_seeds) + 1):
                cell.results.append(run_ours(algo, e, seed, steps, a.extra, keep)
                                    if who == "ours"
                                    else run_sb3(algo, e, seed, steps))
            cells.append(cell)
            print(cell.line(), flush=True)
            if a.json:
                Path(a.json).write_text(json.dumps(
                    [{"env": c.env, "who": c.who, "algo": c.algo, "results": c.results}
                     for c in cells], indent=1))
    rows = verdicts(cells, envs, a.quick)
    print("\nper env and evaluation mode, the best of ours against the best of SB3's (ratio: "
          "our training seconds / SB3's; met: evaluation at least SB3's in at most 0.5x its "
          "time):")
    for r in rows:
        for mode in MODES:
            v = r[mode]
            print(f"  {r['env']:<26} {mode:<8} ours {v['ours']} {v['ours_eval']:.2f}, SB3 "
                  f"{v['sb3']} {v['sb3_eval']:.2f}, {v['wall_ratio']:.2f}x: "
                  f"{'met' if v['met'] else 'not met'}")
    if rows:
        print(f"  met on {sum(r['met'] for r in rows)} of {len(rows)} envs (in both modes)")
    if a.markdown and rows:
        print("\n" + markdown(rows))


if __name__ == "__main__":
    main()
