#!/usr/bin/env python
"""Benchmark: continuous control for ``launch --workers 2`` (presets) against stable-baselines3
with the rl-baselines3-zoo hyperparameters, both on this machine in this one run.

Tasks (``--tasks``, comma separated):

- ``halfcheetah``: PPO on HalfCheetah-v5 for ``--steps`` env steps (1M), ours (the
  HalfCheetah-v5/ppo preset) against SB3 PPO with the zoo's HalfCheetah settings (1 env, 512
  steps, 20 epochs of minibatches of 64, lr 2.06e-5, VecNormalize). Reported: the mean of
  the last 20 training episodes at the end, a 10-episode evaluation of the final policy
  (sampled actions, normalization frozen) and the wall-clock of the whole command.
- ``pendulum``: time to a mean of -200 over the last 20 training episodes on Pendulum-v1 for
  our a3c, a2c and ppo (presets), against SB3 PPO and SB3 A2C with the zoo's Pendulum
  settings (gSDE as the zoo uses it), each until solved or its budget.
- ``lunar``: PPO on LunarLanderContinuous-v3 (preset) until a mean of 200 or 1M env steps;
  the time it took (SB3 is not rerun here: the zoo reports 271 +/- 32 at 1M steps).

SB3 keeps torch's default thread count (2 here), as a user would run it; ours uses one thread
per process. Medians over ``--seeds``.

    pip install -e ".[bench,mujoco,box2d]"
    python scripts/bench_continuous.py --tasks pendulum --seeds 3     # about 5 minutes
    python scripts/bench_continuous.py --tasks pendulum --plot docs/benchmarks/img/pendulum.png
    python scripts/bench_continuous.py --tasks halfcheetah            # about 30 minutes
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from collections import deque
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import first_reaching, launch, plot_curves  # noqa: E402

WINDOW = 20


def sb3_child(task: str, seed: int, steps: int) -> None:
    """Train one SB3 model (the zoo's settings for ``task``); print one JSON line."""
    import numpy as np
    import torch
    from stable_baselines3 import A2C, PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    returns: deque[float] = deque(maxlen=WINDOW)
    target = -200.0 if task.startswith("pendulum") else None
    t0 = time.monotonic()
    solved_at: list[float] = []
    curve: list[tuple[int, float]] = []  # (env steps, return) of each training episode

    class Watch(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    returns.append(float(info["episode"]["r"]))
                    curve.append((int(self.num_timesteps), float(info["episode"]["r"])))
            if target is not None and len(returns) == WINDOW \
                    and statistics.fmean(returns) >= target:
                solved_at.append(time.monotonic() - t0)
                return False
            return True

    def lin(x: float):
        return lambda f: f * x

    if task == "halfcheetah":  # hyperparams/ppo.yml, HalfCheetah-v4
        env = VecNormalize(make_vec_env("HalfCheetah-v5", n_envs=1, seed=seed), gamma=0.98)
        model = PPO("MlpPolicy", env, batch_size=64, n_steps=512, gamma=0.98,
                    learning_rate=2.0633e-05, ent_coef=0.000401762, clip_range=0.1,
                    n_epochs=20, gae_lambda=0.92, max_grad_norm=0.8, vf_coef=0.58096,
                    policy_kwargs=dict(log_std_init=-2, ortho_init=False,
                                       activation_fn=torch.nn.ReLU,
                                       net_arch=dict(pi=[256, 256], vf=[256, 256])),
                    seed=seed, device="cpu")
    elif task == "pendulum-ppo":  # hyperparams/ppo.yml, Pendulum-v1
        env = make_vec_env("Pendulum-v1", n_envs=4, seed=seed)
        model = PPO("MlpPolicy", env, n_steps=1024, gae_lambda=0.95, gamma=0.9, n_epochs=10,
                    ent_coef=0.0, learning_rate=1e-3, clip_range=0.2, use_sde=True,
                    sde_sample_freq=4, seed=seed, device="cpu")
    elif task == "pendulum-a2c":  # hyperparams/a2c.yml, Pendulum-v1
        env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=8, seed=seed), gamma=0.9)
        model = A2C("MlpPolicy", env, ent_coef=0.0, max_grad_norm=0.5, n_steps=8,
                    gae_lambda=0.9, vf_coef=0.4, gamma=0.9, use_rms_prop=True,
                    normalize_advantage=False, learning_rate=lin(7e-4), use_sde=True,
                    policy_kwargs=dict(log_std_init=-2, ortho_init=False), seed=seed,
                    device="cpu")
    else:
        raise SystemExit(f"unknown task {task}")
    model.learn(total_timesteps=steps, callback=Watch())
    wall = time.monotonic() - t0
    out = {"env_steps": int(model.num_timesteps), "train_s": wall,
           "solved_s": solved_at[0] if solved_at else None,
           "window": statistics.fmean(returns) if returns else None, "curve": curve}
    if task == "halfcheetah":  # 10 episodes of the final policy, normalization frozen
        env.training, env.norm_reward = False, False
        rets, obs, ep = [], env.reset(), 0.0
        while len(rets) < 10:
            action, _ = model.predict(obs, deterministic=False)
            obs, _, done, _ = env.step(action)
            ep += float(env.get_original_reward()[0])
            if done[0]:
                rets.append(ep)
                ep = 0.0
        out["eval"] = float(np.mean(rets))
    print(json.dumps(out))


def run_sb3(task: str, seed: int, steps: int) -> dict:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, __file__, "--child", task, "--seed", str(seed),
                           "--steps", str(steps)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"SB3 {task} failed:\n{proc.stderr[-3000:]}")
    return {**json.loads(proc.stdout.strip().splitlines()[-1]), "cmd_s": time.monotonic() - t0}


def run_ours(env: str, algo: str, seed: int, tmp: Path, *args: str) -> dict:
    run = launch(tmp / f"{env}-{algo}-{seed}-{time.monotonic_ns()}", "--workers", "2",
                 "--env", env, "--algo", algo, "--seed", str(seed),
                 "--bind", "tcp://127.0.0.1:*", *args, timeout=7200)
    s = run.summary
    return {"env_steps": s["env_steps"], "train_s": s["wall_s"], "cmd_s": run.wall_s,
            "solved": s["solved"], "window": s.get("return_window"),
            "eval": s.get("eval_return_mean"), "rows": run.rows, "curve": run.curve}


def med(values: list) -> float | None:
    vals = [v for v in values if v is not None]
    return statistics.median(vals) if vals else None


def fmt(x: float | None, spec: str = ".1f") -> str:
    return "-" if x is None else format(x, spec)


def halfcheetah(seeds: list[int], steps: int, tmp: Path) -> None:
    print(f"HalfCheetah-v5, PPO, {steps:,} env steps")
    ours = [run_ours("HalfCheetah-v5", "ppo", s, tmp, "--total-steps", str(steps),
                     "--target-return", "none", "--eval-episodes", "10") for s in seeds]
    base = [run_sb3("halfcheetah", s, steps) for s in seeds]
    for name, rows in (("ours (launch --workers 2)", ours), ("SB3 PPO, zoo settings", base)):
        print(f"  {name:28s} final window {fmt(med([r['window'] for r in rows]))}  "
              f"eval {fmt(med([r['eval'] for r in rows]))}  "
              f"command {fmt(med([r['cmd_s'] for r in rows]))} s  "
              f"(per seed: {', '.join(fmt(r['window'], '.0f') for r in rows)})")
    ratio = med([r["cmd_s"] for r in ours]) / med([r["cmd_s"] for r in base])
    print(f"  wall-clock ours / SB3: {ratio:.2f} (target <= 0.5); return ours - SB3: "
          f"{med([r['window'] for r in ours]) - med([r['window'] for r in base]):+.0f} "
          "(target >= 0)")


def pendulum(seeds: list[int], tmp: Path, plot: str = "") -> None:
    print("Pendulum-v1: seconds of training to a mean of -200 over the last 20 episodes")
    results: dict[str, list[float | None]] = {}
    curves: dict[str, list[list[tuple[int, float]]]] = {}
    for algo, budget in (("a3c", 3_000_000), ("a2c", 3_000_000), ("ppo", 300_000)):
        runs = [run_ours("Pendulum-v1", algo, s, tmp, "--total-steps", str(budget),
                         "--target-return", "-200", "--eval-episodes", "0") for s in seeds]
        results[f"ours {algo}"] = [r["train_s"] if r["solved"] else None for r in runs]
        results[f"ours {algo} steps"] = [r["env_steps"] for r in runs]
        curves[algo] = [r["curve"] for r in runs]
    for task, budget in (("pendulum-ppo", 300_000), ("pendulum-a2c", 2_000_000)):
        runs = [run_sb3(task, s, budget) for s in seeds]
        results[f"SB3 {task[9:]}"] = [r["solved_s"] for r in runs]
        results[f"SB3 {task[9:]} steps"] = [r["env_steps"] for r in runs]
        curves[f"sb3_{task[9:]}"] = [r["curve"] for r in runs]
    if plot:
        plot_curves(curves, plot, title=f"Pendulum-v1, launch --workers 2 (presets) and "
                    f"stable-baselines3 (zoo settings), {len(seeds)} seed(s)", target=-200.0,
                    window=WINDOW)
        print(f"  curves: {plot}")
    sb3 = [med(results[k]) for k in ("SB3 ppo", "SB3 a2c")]
    fastest = min(x for x in sb3 if x is not None) if any(x is not None for x in sb3) else None
    for name in ("ours a3c", "ours a2c", "ours ppo", "SB3 ppo", "SB3 a2c"):
        t = med(results[name])
        ratio = f"  {t / fastest:.2f} x the faster SB3" if t and fastest else ""
        steps = fmt(med(results[name + " steps"]), ",.0f")
        print(f"  {name:9s} {fmt(t)} s median, env steps {steps}"
              f"  (per seed: {', '.join(fmt(x) for x in results[name])}){ratio}")
    print("  target: each of ours <= 0.5 x the faster SB3")


def lunar(seeds: list[int], tmp: Path) -> None:
    print("LunarLanderContinuous-v3, PPO: to a mean of 200 over the last 20 episodes")
    for s in seeds:
        r = run_ours("LunarLanderContinuous-v3", "ppo", s, tmp, "--total-steps", "1000000",
                     "--target-return", "200", "--eval-episodes", "20")
        t = first_reaching(r["rows"], "charts/return_window", 200)
        print(f"  seed {s}: solved {r['solved']}, {r['env_steps']:,} env steps, "
              f"{r['train_s']:.0f} s of training (first >= 200 at {fmt(t, '.0f')} s), "
              f"evaluation {fmt(r['eval'])}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", default="pendulum,lunar,halfcheetah")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--steps", type=int, default=1_000_000, help="HalfCheetah's env steps")
    p.add_argument("--plot", default="", help="pendulum: also write the learning curves to "
                   "this PNG")
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        sb3_child(a.child, a.seed, a.steps)
        return
    seeds = list(range(1, a.seeds + 1))
    tmp = Path(tempfile.mkdtemp(prefix="bench-continuous-"))
    for task in a.tasks.split(","):
        {"halfcheetah": lambda: halfcheetah(seeds, a.steps, tmp),
         "pendulum": lambda: pendulum(seeds, tmp, a.plot),
         "lunar": lambda: lunar(seeds, tmp)}[task]()
        sys.stdout.flush()


if __name__ == "__main__":
    main()
