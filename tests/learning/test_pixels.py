"""Pixel env families over real processes: every algorithm family on the wire, and learning.

Seeded and budgeted in env steps: A3C on MinAtar Breakout with the family's preset reaches a
training mean of 8 within 1.5M env steps (random play: about 0.5; the preset's earlier step
size, 7e-4, stayed near 5 for 5M steps); the other runs are short and assert that the run
completes, logs, checkpoints and rejects nothing on the wire.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from a3c import load_policy
from tests.helpers import cli, first_solved, free_port, need

pytestmark = pytest.mark.slow


def run(tmp_path: Path, *args: str, timeout: float = 240) -> dict:
    run_dir = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--plain", "--run-dir", str(run_dir),
               "--bind", f"tcp://127.0.0.1:{free_port()}", *args, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["rejected"] == {}, s
    assert s["updates"] > 0 and Path(s["checkpoint"]).is_file()
    with (run_dir / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 2 and int(rows[-1]["env_steps"]) > 0
    return s


def test_a3c_learns_minatar_breakout(tmp_path):
    """A3C with the preset reaches a training mean of 8, confirmed by an evaluation, within 1.5M
    env steps in at least one of three seeded runs. One run in about six stays on a plateau near
    6 (episodes of ~74 steps, entropy ~0.4) for all of its budget: 2 of 12 runs of seed 1 on
    2026-12-18 (one of them still at 6.75 after 2.5M steps), where the other ten reached 8 after
    150k-720k steps; two workers interleave differently in each run, so a seed does not repeat.
    A2C (bit-identical per seed) with seed 1 sits on the same plateau (5.5 at 1.5M). Three
    tries fail together about once in 200 runs of a correct preset; a broken one fails all three."""
    need("minatar")

    def one(seed: int) -> dict:
        s = run(tmp_path / f"seed{seed}", "--env", "MinAtar/Breakout-v1", "--seed", str(seed),
                "--target-return", "8", "--total-steps", "1500000", "--eval-episodes", "10")
        assert s["eval_episodes"] == 10
        return s

    tries = [(seed, s["solved"], s["confirmations"][-1] if s["confirmations"] else None,
              s["env_steps"]) for seed, s in enumerate(first_solved((1, 2, 3), one), start=1)]
    # the window that crossed 8 and the evaluation of those parameters that confirmed it; the
    # window at the stop may be a little lower, as episodes go on being booked while the
    # confirmation runs (7.9 once, in CI on 2026-12-24)
    assert tries[-1][1] and tries[-1][2]["window"] >= 8 and tries[-1][2]["passed"], tries
    assert tries[-1][2]["eval_mean"] >= 8, tries


# The pixel actor-critic preset's settings, spelled out for the tests' own envs (a custom env
# has no family preset), over the paper's settings as the preset is
PIXEL_AC_FLAGS = ("--defaults", "a3c-paper", "--lstm", "--lstm-size", "256",
                  "--envs-per-worker", "16", "--t-max", "5", "--rms-eps", "1e-5",
                  "--max-grad-norm", "0.5", "--pixel-norm", "frame", "--seed", "1",
                  "--eval-episodes", "0")


@pytest.mark.parametrize("algo", ["a3c", "impala"])
def test_cnn_lstm_reads_a_two_pixel_dot_with_frame_standardization(tmp_path, algo):
    """The pixel actor-critic preset's settings (A3C CNN, LSTM(256), RMSProp 7e-4, eps 1e-5,
    clip 0.5, 16 envs x 5 steps) with --pixel-norm frame learn where a 2x2 dot is: a mean of
    +18 of 20 after 29k-41k env steps with seed 1, for A3C (gradients) as for IMPALA (uint8
    rollouts with their LSTM state and bootstrap frame). Measured once with plain 1/255
    scaling instead: A3C's policy settled on one side (about 0) for all of 90 s, which is how
    A3C failed on Pong. The budget is ten times the steps measured."""
    s = run(tmp_path, "--env", "tests.dot_env:Dot", *PIXEL_AC_FLAGS, "--algo", algo,
            "--target-window", "50", "--target-return", "18", "--total-steps", "400000")
    assert s["solved"] and s["algo"] == algo, s


@pytest.mark.timeout(900)
def test_a3c_cnn_lstm_learns_catch_where_the_reward_comes_26_steps_after_the_move(tmp_path):
    """The pixel actor-critic preset's settings on tests/catch_env.py: a 2x2 ball falls for up
    to 26 steps and only the catch scores, as a point in Pong. Random play scores about -8 of
    +10; two runs reached +4 after 319k and 369k steps and +9 by 500k (2,700 steps/s on 2
    cores); the budget is 1.2M steps."""
    s = run(tmp_path, "--env", "tests.catch_env:Catch", *PIXEL_AC_FLAGS, "--no-rms-eps-inside",
            "--target-window", "20", "--target-return", "4", "--total-steps", "1200000",
            timeout=840)
    assert s["solved"], s


def test_dqn_on_doom_with_stacked_frames_sends_one_frame_per_step(tmp_path):
    need("vizdoom")
    s = run(tmp_path, "--env", "VizdoomBasic-v1", "--algo", "dqn", "--seed", "2",
            "--total-steps", "2500", "--learning-starts", "500", "--buffer-size", "5000",
            "--replay-ratio", "1", "--target-return", "none", "--eval-episodes", "2")
    assert s["env_steps"] >= 2500 and s["eval_episodes"] == 2
    run_dir = tmp_path / "run"
    cfg = (run_dir / "config.yaml").read_text()
    assert "frame_stack: 4" in cfg  # the DQN preset stacks 4 frames
    with (run_dir / "metrics.csv").open() as f:
        sizes = [float(r["losses/replay_size"]) for r in csv.DictReader(f)
                 if r["losses/replay_size"]]
    # the learner checks that transitions carry one [1, 84, 84] frame per step (a stack of
    # four is rejected as a shape error, and run() asserted nothing was rejected); its
    # replay rebuilt the stacks and learned from them
    assert sizes and max(sizes) >= 2000


def test_ppo_on_a_retro_game_with_one_emulator_per_process(tmp_path):
    need("stable_retro")
    s = run(tmp_path, "--env", "retro:Airstriker-Genesis-v0", "--algo", "ppo", "--seed", "3",
            "--envs-per-worker", "2", "--t-max", "32", "--total-steps", "600",
            "--target-return", "none", "--eval-episodes", "0")
    assert s["env_steps"] >= 600


def test_a2c_on_mario(tmp_path):
    need("gym_super_mario_bros")
    s = run(tmp_path, "--env", "mario:SuperMarioBros-1-1-v0", "--algo", "a2c", "--seed", "4",
            "--envs-per-worker", "2", "--total-steps", "600", "--target-return", "none",
            "--eval-episodes", "1")
    assert s["env_steps"] >= 600 and s["eval_episodes"] == 1
    # the family preset: RIGHT_ONLY's 5 actions, gamma 0.9; the saved policy plays that env
    cfg = (tmp_path / "run" / "config.yaml").read_text()
    assert "actions: RIGHT_ONLY" in cfg and "gamma: 0.9" in cfg
    policy = load_policy(tmp_path / "run")
    env = policy.make_env()
    obs, _ = env.reset(seed=0)
    assert env.action_space.n == 5 and 0 <= int(policy.act(obs)[0]) < 5
    env.close()


def test_a3c_trains_on_envpool_and_evaluates_on_ale(tmp_path):
    """envpool:Pong-v5: the workers' envs are one EnvPool each, the Atari preset applies
    (20-step rollouts), whole games are reported, and the final evaluation plays ale-py's
    Pong (a whole game of 21 points lost or won)."""
    need("envpool")
    s = run(tmp_path, "--env", "envpool:Pong-v5", "--seed", "5", "--envs-per-worker", "2",
            "--total-steps", "4000", "--target-return", "none", "--eval-episodes", "1")
    assert s["env_steps"] >= 4000 and s["episodes"] >= 1 and s["eval_episodes"] == 1
    assert -21 <= s["eval_return_mean"] <= 21
    cfg = (tmp_path / "run" / "config.yaml").read_text()
    assert "t_max: 20" in cfg and "lstm: true" in cfg
    with (tmp_path / "run" / "episodes.csv").open() as f:
        games = [float(r["return"]) for r in csv.DictReader(f)]
    # an untrained policy loses whole games, by 21 points or close to it (not 1 per life)
    assert games and all(-21 <= g <= -15 for g in games), games
