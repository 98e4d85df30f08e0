#!/usr/bin/env python
"""Benchmark: where one worker's time goes, on one core, with no learner and no wire.

Builds what a worker of ``launch --env ENV --algo ALGO`` builds (the resolved preset, its
vector env, model and payload builder) and times its payloads: the env's share (the vector
env's steps), the model's (acting, and the gradient where the payload is one) and the rate they
allow a worker core, the ceiling of ``launch`` on that core, since the learner and the wire
only add to it. For an ALE game also the emulator alone (the frames the agent step skips, and
the two screens its max-pool reads, through ale-py's own calls): the baseline no preprocessing
or model can beat. Last, this core's float32 matrix product rate, the yardstick for comparing
machines and days (the same code ran at 8,100 and at 5,000 Pong frames/s on two days here).

    python scripts/bench_worker.py                        # Pong, A3C's preset
    python scripts/bench_worker.py --env ALE/Breakout-v5 --rollouts 30
    python scripts/bench_worker.py --env CartPole-v1
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


class TimedEnv:
    """A vector env whose ``step`` adds its seconds to ``spent``; the rest passes through."""

    def __init__(self, venv: Any):
        self.venv = venv
        self.spent = 0.0
        self.steps = 0  # agent steps: vector steps times envs

    def step(self, actions: Any) -> Any:
        t0 = time.perf_counter()
        out = self.venv.step(actions)
        self.spent += time.perf_counter() - t0
        self.steps += self.venv.num_envs
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self.venv, name)


def probe(spec: str, env_kwargs: dict[str, Any], steps: int = 3000) -> tuple[int, float | None]:
    """One env of ``spec`` as its family makes it: the frames each agent step emulates (the
    ``frame_skip`` of AtariPreprocessing or ``_skip`` of MaxAndSkipObservation in its chain; 1
    where none skips) and, where an ALE emulator is at its bottom (ale-py's games, and
    EnvPool's, whose single envs are ale-py's), ms per agent step of that emulator alone: the
    skipped frames and the two screens a max-pool reads, through ale-py's own calls."""
    import numpy as np

    from envs import make_env

    top = make_env(spec, **env_kwargs)
    try:
        skip = 1
        env: Any = top
        while env is not None and skip == 1:
            value = getattr(env, "frame_skip", getattr(env, "_skip", None))
            skip = value if isinstance(value, int) and value > 1 else 1
            env = getattr(env, "env", None)
        ale = getattr(top.unwrapped, "ale", None)
        if ale is None or skip == 1:
            return skip, None
        top.reset(seed=0)
        actions = top.unwrapped._action_set  # type: ignore[attr-defined]
        rows, cols = ale.getScreenDims()
        screens = np.empty((2, rows, cols), np.uint8)
        rng = np.random.default_rng(0)
        t0 = time.perf_counter()
        for _ in range(steps):
            a = actions[rng.integers(len(actions))]
            for _ in range(skip):
                ale.act(a)
            ale.getScreenGrayscale(screens[0])
            ale.getScreenGrayscale(screens[1])
            if ale.game_over():
                ale.reset_game()
        return skip, (time.perf_counter() - t0) / steps * 1e3
    finally:
        top.close()


def matmul_gflops() -> float:
    import torch

    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    times = []
    for _ in range(15):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2 * 1024 ** 3 / statistics.median(times[3:]) / 1e9


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="PongNoFrameskip-v4")
    p.add_argument("--algo", default="a3c")
    p.add_argument("--rollouts", type=int, default=60, help="payloads timed (after 5 unused)")
    p.add_argument("--target", type=float, default=5000.0,
                   help="frames/s per core aimed at")
    a = p.parse_args()

    import torch

    torch.set_num_threads(1)
    from a3c.acting.stepper import Stepper
    from a3c.config.algorithms import algorithm, load
    from a3c.config.resolve import resolve
    from a3c.nn.models import build_model
    from a3c.nn.params import FlatParams
    from envs import make_vec_env

    cfg = resolve({"env": a.env, "algo": a.algo}).cfg
    venv = make_vec_env(cfg.env, cfg.envs_per_worker, cfg.env_kwargs)
    skip, emu = probe(cfg.env, cfg.env_kwargs)
    timed = TimedEnv(venv)
    model = build_model(cfg, venv.single_observation_space, venv.single_action_space)
    flat = FlatParams(model)
    stepper = Stepper(timed, model, cfg.seed)  # type: ignore[arg-type]
    agent = load(algorithm(cfg.algo).agent)(cfg, stepper, flat, 0, cfg.seed)
    totals, envs, steps = [], [], []
    gradient = False
    for i in range(5 + a.rollouts):
        timed.spent, timed.steps = 0.0, 0
        t0 = time.perf_counter()
        tensors, _, _ = agent.produce(None)
        if i >= 5:  # the first payloads pay for allocations and warm caches
            totals.append(time.perf_counter() - t0)
            envs.append(timed.spent)
            steps.append(timed.steps)
        gradient = "grad" in tensors
    venv.close()
    per = [1e3 * t / n for t, n in zip(totals, steps, strict=True)]
    env_per = [1e3 * t / n for t, n in zip(envs, steps, strict=True)]
    total, env = statistics.median(per), statistics.median(env_per)
    model_ms = statistics.median([t - e for t, e in zip(per, env_per, strict=True)])
    print(f"{cfg.algo} on {cfg.env}: {cfg.envs_per_worker} envs x {cfg.t_max} steps per "
          f"payload, {skip} frame(s) per agent step; medians over {a.rollouts} payloads, one "
          f"core")
    print(f"  env (vector env steps):        {env:.3f} ms per agent step")
    what = "acting and gradient" if gradient else "acting"
    print(f"  model ({what}):{' ' * (22 - len(what))}{model_ms:.3f} ms")
    frames = f", {skip * 1e3 / total:,.0f} frames/s" if skip > 1 else ""
    print(f"  whole payload:                 {total:.3f} ms -> {1e3 / total:,.0f} agent steps/s"
          f"{frames} per worker core (the ceiling of launch here)")
    if emu is not None:
        print(f"  the emulator alone:            {emu:.3f} ms -> {skip * 1e3 / emu:,.0f} frames/s; "
              f"the worker's rate is {emu / total:.2f} of it")
        print(f"  emulator + model:              {emu + model_ms:.3f} ms -> "
              f"{skip * 1e3 / (emu + model_ms):,.0f} frames/s per core with no preprocessing")
        print(f"  {a.target:,.0f} frames/s per core needs {skip * 1e3 / a.target:.3f} ms per "
              f"agent step; this worker takes {total / (skip * 1e3 / a.target):.2f} times that")
    print(f"  this core's float32 1024^3 matrix product: {matmul_gflops():.1f} GFLOP/s")


if __name__ == "__main__":
    from a3c.errors import UserError

    try:
        main()
    except UserError as e:  # a spec or setting the resolver or the env registry refused
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
