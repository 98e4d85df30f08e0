"""Every algorithm learns on the one transport (2 workers, real processes, seeded budgets).

The budgets are several times what these runs typically need (see the figures in each test);
asynchrony means a seed does not fix the interleaving, so they leave room for it.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.helpers import cli, first_solved, free_port

pytestmark = pytest.mark.slow


def launch(tmp_path: Path, *args: str) -> dict:
    run_dir = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--plain", "--run-dir", str(run_dir), "--bind",
               f"tcp://127.0.0.1:{free_port()}", *args, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads((run_dir / "summary.json").read_text())
    if s["solved"]:  # "solved" is what the final evaluation found, not the window alone
        assert s["eval_return_mean"] >= s["target_return"], s
        checks = s["confirmations"]
        assert checks[-1]["passed"] and checks[-1]["eval_mean"] == round(s["eval_return_mean"], 4)
        assert not any(c["passed"] for c in checks[:-1]), checks
    return s


@pytest.mark.parametrize("algo,budget", [
    ("a2c", 1_000_000),  # about 150k steps, 3 s
    ("ppo", 300_000),  # about 30k steps, 5 s
    ("dqn", 200_000),  # about 20k steps, 8 s
])
def test_cartpole_reaches_195(tmp_path, algo, budget):
    s = launch(tmp_path, "--algo", algo, "--seed", "11", "--target-return", "195",
               "--total-steps", str(budget))
    assert s["solved"] and s["confirmations"][-1]["window"] >= 195, s
    assert s["algo"] == algo and s["env_steps"] <= budget + 10_000


@pytest.mark.parametrize("algo,budget", [
    ("impala", 1_000_000),  # 110k-162k steps over seeds 1-5
    ("pg", 1_000_000),  # 35k-173k steps over seeds 21-36
])
def test_launch_with_two_workers_solves_cartpole(tmp_path, algo, budget):
    """`launch --workers 2 --algo X` as a user types it: CartPole-v1's own 475 threshold."""
    s = launch(tmp_path, "--algo", algo, "--seed", "12", "--eval-episodes", "5")
    assert s["solved"] and s["confirmations"][-1]["window"] >= 475 and s["env_steps"] <= budget, s
    assert s["algo"] == algo and s["eval_episodes"] == 5


@pytest.mark.parametrize("seed", [1, 2])
def test_solved_holds_under_an_evaluation(tmp_path, seed):
    """`launch --algo pg` with CartPole's preset: with seed 1 the training window reached 475
    after 0.48 s while the policy evaluated at 289 (2026-12-20). Now that window starts an
    evaluation, and the run goes on until one reaches the target (checked in launch())."""
    s = launch(tmp_path, "--algo", "pg", "--seed", str(seed))
    assert s["solved"] and s["stop_reason"] == "target" and s["stop_on"] == "eval", s
    assert s["eval_episodes"] == 20 and s["confirmations"], s


def test_qlearn_solves_slippery_frozenlake_greedily(tmp_path):
    s = launch(tmp_path, "--algo", "qlearn", "--env", "FrozenLake-v1", "--seed", "5",
               "--target-return", "none", "--eval-episodes", "1000")
    assert s["eval_episodes"] == 1000
    assert s["eval_return_mean"] >= 0.7, s  # the greedy success rate over 1000 episodes
    proc = cli("eval", "--checkpoint", str(tmp_path / "run"), "--episodes", "100",
               "--show-table", check=True)
    assert "greedy policy" in proc.stdout and "G" in proc.stdout


@pytest.mark.parametrize("algo,budget", [
    ("ppo", 150_000),  # -200 in 53k-61k env steps (seeds 1-2), 12-13 s
    ("a3c", 1_500_000),  # -200 in 600k-740k env steps (seeds 1-3), 14-17 s
])
def test_pendulum_continuous_torque_reaches_minus_250(tmp_path, algo, budget):
    """A Gaussian policy on a Box action space (the presets for Pendulum-v1), solved in at
    least one of three seeded runs. A3C's two workers interleave differently in each run, so
    a seed does not repeat: in CI on 2026-12-24 seed 5's window first crossed -250 at 938k env
    steps and seven confirmations evaluated -262 to -491, unsolved in 1.5M, where the CI run
    before solved it in 25 s (seeds 1-3 measured: 600k-740k). A broken learner fails all
    three."""
    tries = first_solved((5, 6, 7), lambda seed: launch(
        tmp_path / f"seed{seed}", "--env", "Pendulum-v1", "--algo", algo, "--seed", str(seed),
        "--target-return", "-250", "--total-steps", str(budget), "--eval-episodes", "10"))
    s = tries[-1]
    assert s["solved"] and s["confirmations"][-1]["window"] >= -250, tries
    assert s["env_steps"] <= budget + 40_000


@pytest.mark.parametrize("env,target", [
    ("tests.multi_env:MultiTarget", 15.2),  # solved in about 53k env steps; random: 5.3
    ("tests.multi_env:CopyBits", 7.6),  # about 107k; random: 4
])
def test_multi_discrete_and_multi_binary_actions_are_learned(tmp_path, env, target):
    s = launch(tmp_path, "--env", env, "--algo", "a3c", "--defaults", "a3c-paper",
               "--optimizer", "adam", "--lr", "1e-3", "--gamma", "0.9", "--seed", "3",
               "--target-return", str(target), "--total-steps", "600000", "--eval-episodes",
               "10")
    assert s["solved"] and s["confirmations"][-1]["window"] >= target, s
    assert s["eval_return_mean"] >= target - 1.5, s
