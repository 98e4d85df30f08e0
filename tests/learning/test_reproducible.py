"""Seeded synchronous runs are bit-identical: the same --seed and number of workers give the
same final parameters, optimizer state, training episodes and evaluation, whichever worker
process happened to start first. The asynchronous modes (a3c with several workers, impala,
ppo --async, dqn) apply payloads in arrival order and are not expected to be."""

from __future__ import annotations

import csv
import json

import pytest

from a3c.runs.checkpoint import content_digest, load_checkpoint
from tests.helpers import cli

RUNS = {
    "a2c": ("--algo", "a2c", "--workers", "2", "--total-steps", "20000"),
    "ppo": ("--algo", "ppo", "--no-async", "--workers", "2", "--total-steps", "6000"),
    # the workers' reward statistics are merged in slot order, not arrival order (the
    # checkpoint's model holds them, to the last bit)
    "ppo-norm-reward": ("--algo", "ppo", "--no-async", "--workers", "2", "--norm-reward",
                        "--total-steps", "6000"),
    "a3c": ("--algo", "a3c", "--workers", "1", "--total-steps", "20000"),
    "qlearn": ("--algo", "qlearn", "--env", "FrozenLake-v1", "--workers", "1",
               "--total-steps", "20000"),
}


def fingerprint(run_dir) -> dict:
    """What must repeat: the final checkpoint's model and optimizer, the counters, every
    training episode (return and length; their order across workers is arrival order) and
    the final evaluation."""
    ckpt = load_checkpoint(run_dir).payload
    with (run_dir / "episodes.csv").open() as f:
        episodes = sorted((r["return"], r["length"]) for r in csv.DictReader(f))
    s = json.loads((run_dir / "summary.json").read_text())
    return {"params": content_digest({"model": ckpt["model"], "optim": ckpt["optimizer"]}),
            "episodes": episodes, "env_steps": s["env_steps"], "updates": s["updates"],
            "eval": (s["eval_return_mean"], s["eval_return_std"])}


def run(tmp_path, name: str, seed: int, args: tuple[str, ...]) -> dict:
    run_dir = tmp_path / name
    proc = cli("launch", "--plain", "--seed", str(seed), "--target-return", "none",
               "--eval-episodes", "6", "--run-dir", str(run_dir), *args, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return fingerprint(run_dir)


@pytest.mark.parametrize("algo", sorted(RUNS))
def test_the_same_seed_gives_the_same_run(tmp_path, algo):
    args = RUNS[algo]
    first, second = (run(tmp_path, f"run{i}", 7, args) for i in (1, 2))
    assert first["episodes"], "no episodes finished"
    assert first == second
    other = run(tmp_path, "other-seed", 8, args)
    assert other["params"] != first["params"]  # the fingerprint sees a different run


def test_a_seeded_synchronous_run_stops_at_its_target_the_same_way(tmp_path):
    """a2c with CartPole's preset and its 475 target: its episodes are booked in slot order
    when each step is taken, the window is judged after each, the confirmation starts at the
    step the window reached the target and holds the workers until it is judged, so two runs
    stop at the same step with the same window (63.75 against 68.45 on 2026-12-20)."""
    def stopped(name: str) -> dict:
        run_dir = tmp_path / name
        proc = cli("launch", "--plain", "--seed", "1", "--algo", "a2c", "--workers", "2",
                   "--run-dir", str(run_dir), timeout=300)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        s = json.loads((run_dir / "summary.json").read_text())
        assert s["solved"] and s["confirmations"][-1]["passed"], s
        with (run_dir / "episodes.csv").open() as f:
            order = [(r["return"], r["length"]) for r in csv.DictReader(f)]
        return {**fingerprint(run_dir), "order": order,
                **{k: s[k] for k in ("episodes", "return_window", "confirmations")}}

    first, second = stopped("run1"), stopped("run2")
    assert first == second
