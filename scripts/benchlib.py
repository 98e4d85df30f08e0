"""What the benchmark scripts share: run ``launch`` as its own command and read its run folder."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Run:
    wall_s: float  # the whole command, process start to exit
    summary: dict
    rows: list[dict]  # metrics.csv
    output: str
    curve: list[tuple[int, float]]  # episodes.csv: (env steps, return) of each training episode


def launch(run_dir: Path, *args: str, timeout: float) -> Run:
    """``launch --workers ... ARGS`` into ``run_dir``; raises with its output if it fails."""
    cmd = [sys.executable, "-m", "a3c.app.cli", "launch", "--plain", "--run-dir", str(run_dir),
           *args]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env={**os.environ, "PYTHONWARNINGS": "ignore"})
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout}\n"
                           f"{proc.stderr}")
    summary = json.loads((run_dir / "summary.json").read_text())
    with (run_dir / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    with (run_dir / "episodes.csv").open() as f:
        curve = [(int(r["env_steps"]), float(r["return"])) for r in csv.DictReader(f)]
    return Run(wall, summary, rows, proc.stdout, curve)


def series(rows: list[dict], key: str) -> list[tuple[float, float]]:
    """(wall_s, value) for the rows where ``key`` has a value."""
    return [(float(r["wall_s"]), float(r[key])) for r in rows if r.get(key)]


def first_reaching(rows: list[dict], key: str, threshold: float) -> float | None:
    """Training seconds at the first row whose ``key`` is at least ``threshold``."""
    for wall, value in series(rows, key):
        if value >= threshold:
            return wall
    return None


def value_at(rows: list[dict], key: str, seconds: float) -> float | None:
    """The last value of ``key`` logged at or before ``seconds`` of training."""
    out = None
    for wall, value in series(rows, key):
        if wall > seconds:
            break
        out = value
    return out


def value_at_steps(rows: list[dict], key: str, steps: float) -> float | None:
    """The last value of ``key`` logged at or before ``steps`` env steps."""
    out = None
    for r in rows:
        if r.get(key) and r.get("env_steps"):
            if float(r["env_steps"]) > steps:
                break
            out = float(r[key])
    return out


def episodes_mean_at(run_dir: Path, steps: float, last: int = 100) -> float | None:
    """The mean return of the last ``last`` training episodes ended by ``steps`` env steps
    (episodes.csv; the MinAtar paper's curves are such a moving average over 100)."""
    with (run_dir / "episodes.csv").open() as f:
        returns = [float(r["return"]) for r in csv.DictReader(f)
                   if float(r["env_steps"]) <= steps]
    return sum(returns[-last:]) / last if len(returns) >= last else None


def successes_line(run_dir: Path, every_s: float = 600.0) -> str | None:
    """When the env reports success (episodes.csv's success column): the training time and
    env steps of the first successful episode, and the share of successes per ``every_s``
    seconds of training."""
    with (run_dir / "episodes.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r.get("success") in ("0", "1")]
    if not rows:
        return None
    first = next((r for r in rows if r["success"] == "1"), None)
    head = ("no training episode succeeded" if first is None else
            f"first successful training episode after {float(first['wall_s']) / 60:.1f} min "
            f"({int(first['env_steps']):,} env steps)")
    shares = []
    end = max(float(r["wall_s"]) for r in rows)
    t = 0.0
    while t < end:
        part = [r["success"] == "1" for r in rows if t <= float(r["wall_s"]) < t + every_s]
        shares.append(f"{sum(part) / len(part):.1%}" if part else "-")
        t += every_s
    return (f"{head}; successful training episodes per {every_s / 60:.0f} min: "
            f"{', '.join(shares)}")


def return_after_minutes(doc: str, *, env: str, algo: str, minutes: float, port: int,
                         eval_episodes: int = 100, info_keys: tuple[str, ...] = ()) -> None:
    """The command line of the "return reached after N minutes" benchmarks."""
    import argparse
    import statistics
    import tempfile

    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument("--env", default=env)
    p.add_argument("--algo", default=algo)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--minutes", type=float, default=minutes)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--eval-episodes", type=int, default=eval_episodes)
    p.add_argument("--random-episodes", type=int, default=eval_episodes,
                   help="episodes of uniformly random play, the baseline (0 skips it)")
    p.add_argument("--at-steps", default="1e6,2e6,5e6,1e7",
                   help="also report the training return at these env steps (comma list)")
    p.add_argument("extra", nargs="*", help="more launch flags, after --")
    a = p.parse_args()
    run_dir = Path(tempfile.mkdtemp(prefix="bench-")) / "run"
    run = launch(run_dir, "--workers", str(a.workers), "--env", a.env, "--algo", a.algo,
                 "--seed", str(a.seed), "--target-return", "none",
                 "--time-limit", str(a.minutes * 60), "--eval-episodes", str(a.eval_episodes),
                 "--bind", f"tcp://127.0.0.1:{port}", *a.extra, timeout=a.minutes * 60 + 600)
    s, rows = run.summary, run.rows
    print(f"{a.algo} on {a.env}, {a.workers} workers, run folder {run_dir}")
    # steps over the whole training time: PPO's steps arrive in whole rollouts, so most
    # metrics intervals count none and a median over them says 0
    print(f"env steps {s['env_steps']:,} in {s['wall_s']:.0f} s "
          f"({s['env_steps'] / max(s['wall_s'], 1e-9):,.0f} steps/s), "
          f"{s['updates']:,} updates, {s['episodes']:,} episodes")
    for minute in (1, 2, 5, 10, 15, 20, 30, 60):
        if minute * 60 <= s["wall_s"] + 1:
            v = value_at(rows, "charts/return_window", minute * 60)
            print(f"  mean training return (the stop rule's window) after {minute:>2} min: "
                  f"{'-' if v is None else f'{v:.2f}'}")
    for mark in (float(x) for x in a.at_steps.split(",") if x):
        if mark <= s["env_steps"]:
            v = value_at_steps(rows, "charts/return_window", mark)
            m = episodes_mean_at(run_dir, mark)
            print(f"  mean training return at {mark:,.0f} env steps: "
                  f"{'-' if v is None else f'{v:.2f}'} (window), "
                  f"{'-' if m is None else f'{m:.2f}'} (last 100 episodes)")
    line = successes_line(run_dir)
    if line:
        print(line)
    if s["eval_episodes"]:
        rate = s.get("eval_success_rate")
        print(f"final evaluation: {s['eval_return_mean']:.2f} +/- {s['eval_return_std']:.2f} "
              f"over {s['eval_episodes']} episodes"
              + ("" if rate is None else f", success (info['is_success']) in {rate:.0%}"))
    sys.path.insert(0, str(ROOT))  # the project's modules, for the replays below
    if info_keys and a.eval_episodes:
        from a3c.app.api import load_policy

        policy = load_policy(run_dir)
        played = play_episodes(a.env, a.eval_episodes, a.seed + 10_000, policy)
        print(f"the final policy again, {len(played)} episodes: {info_line(played, info_keys)}")
        played = play_episodes(a.env, a.eval_episodes, a.seed + 20_000, policy,
                               deterministic=True)
        print(f"the final policy's most likely actions, {len(played)} episodes: "
              f"{info_line(played, info_keys)}")
    if a.random_episodes:
        from a3c.config.resolve import read_run_config

        # in the run's env kwargs: random play over the actions the agent had (a preset's
        # RIGHT_ONLY on Mario), not the env's default set
        kwargs = read_run_config(str(run_dir)).get("env_kwargs") or {}
        rand = play_episodes(a.env, a.random_episodes, a.seed, env_kwargs=kwargs)
        returns = [ret for ret, _ in rand]
        print(f"uniformly random actions: {statistics.mean(returns):.2f} +/- "
              f"{statistics.pstdev(returns):.2f} over {len(rand)} episodes (the evaluation env)"
              + (f"; {info_line(rand, info_keys)}" if info_keys else ""))


def info_line(played: list[tuple[float, dict]], keys: tuple[str, ...]) -> str:
    """The mean (a fraction, for flags) and the maximum of each key of the episodes' last info,
    and their mean return."""
    import statistics

    parts = [f"return {statistics.mean(r for r, _ in played):.2f}"]
    for key in keys:
        values = [float(info.get(key, 0)) for _, info in played]
        parts.append(f"{key} mean {statistics.mean(values):.3g}, max {max(values):.3g}")
    return "; ".join(parts)


def play_episodes(spec: str, episodes: int, seed: int, policy: Any = None,
                  deterministic: bool = False, env_kwargs: dict | None = None
                  ) -> list[tuple[float, dict]]:
    """(return, last info) of ``episodes`` episodes in ``spec``'s evaluation env (no
    training-only wrappers: real game scores) by ``policy`` (an ``a3c.app.api.Policy``, its
    actions sampled as the final evaluation's, or its most likely ones if ``deterministic``)
    or, without one, uniformly random actions in the env made with ``env_kwargs``: the
    baseline a trained agent is compared with."""
    sys.path.insert(0, str(ROOT))
    from envs import make_env

    env = (policy.make_env() if policy is not None
           else make_env(spec, training=False, **(env_kwargs or {})))
    env.action_space.seed(seed)
    out = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            state = None
            total, done = 0.0, False
            while not done:
                if policy is None:
                    action = env.action_space.sample()
                else:
                    action, state = policy.act(obs, state, deterministic=deterministic)
                obs, reward, terminated, truncated, info = env.step(action)
                total += float(reward)
                done = terminated or truncated
            # family envs record real scores below their training wrappers
            out.append((float(info["episode"]["r"]) if "episode" in info else total, info))
    finally:
        env.close()
    return out


def plot_curves(curves: dict[str, list[list[tuple[int, float]]]], path: str, *, title: str,
                target: float | None, window: int) -> None:
    """A PNG of training returns against env steps: for each candidate (``sb3_NAME`` for a
    stable-baselines3 baseline, else ours) one line per seed, each the running mean of the last
    ``window`` episodes of its (env steps, return) pairs, as a stop rule judges them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5))
    for i, (name, runs) in enumerate(curves.items()):
        label = f"SB3 {name[4:].upper()}" if name.startswith("sb3_") else f"ours: {name}"
        for k, curve in enumerate(runs):
            steps = [s for s, _ in curve]
            rets = [r for _, r in curve]
            mean = [sum(rets[max(0, j - window + 1):j + 1]) / (j + 1 - max(0, j - window + 1))
                    for j in range(len(rets))]
            ax.plot(steps, mean, color=f"C{i}", alpha=0.8, linewidth=1.2,
                    label=label if k == 0 else None)
    if target is not None:
        ax.axhline(target, linestyle="--", color="gray", linewidth=1)
    ax.set_xlabel("env steps")
    ax.set_ylabel(f"mean return of the last {window} training episodes")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
