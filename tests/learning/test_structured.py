"""Dict, nested Dict and Tuple observations with action masks, learned with the defaults and
no wrapper (tests/dict_env.py: reading the target scores 10, respecting the mask without
reading it about 5; a masked action costs -10 and ends the episode)."""

from __future__ import annotations

import csv
import json

import pytest

from a3c import load_policy
from tests.helpers import cli, free_port

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("structure,algo,budget", [
    ("dict", "a3c", 1_000_000),  # 150k-300k steps over seeds 1-4
    ("nested", "ppo", 500_000),  # 67k-85k steps over seeds 1-3
    ("tuple", "dqn", 300_000),  # the mask from action_masks(); about 20k steps
])
def test_a_structured_env_with_a_mask_is_learned_and_no_masked_action_is_taken(
        tmp_path, structure, algo, budget):
    run_dir = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--plain", "--run-dir", str(run_dir), "--bind",
               f"tcp://127.0.0.1:{free_port()}", "--env", "tests.dict_env:Pick",
               "--env-kwargs", json.dumps({"structure": structure}), "--algo", algo,
               "--seed", "1", "--target-return", "9.5", "--total-steps", str(budget),
               timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads((run_dir / "summary.json").read_text())
    # 20 sampled episodes of the final policy: 8.85-9.65 over those seeds (random: about 5)
    assert s["solved"] and s["eval_return_mean"] >= 8.0, s
    returns = [float(r["return"]) for r in csv.DictReader((run_dir / "episodes.csv").open())]
    assert len(returns) >= 500 and min(returns) >= 0.0  # not one masked action in training
    # a3c play steps the env's own dicts (a masked action would cost -10)
    played = cli("play", "--checkpoint", str(run_dir), "--episodes", "3", timeout=120)
    assert played.returncode == 0, played.stderr
    assert [float(line.split()[3]) >= 0 for line in played.stdout.splitlines()
            if line.startswith("episode ")] == [True] * 3
    # the Python API acts on the dict the env returns, within its mask
    policy = load_policy(run_dir)
    env = policy.make_env()
    obs, _ = env.reset(seed=5)
    for _ in range(300):
        action, _ = policy.act(obs)
        allowed = obs["action_mask"]
        assert allowed[int(action)], (obs, action)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
