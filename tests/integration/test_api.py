"""The Python API: ``train`` runs the same processes as ``launch``, ``load_policy`` acts."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import gymnasium as gym
import numpy as np
import pytest

from a3c import load_policy, train
from a3c.app import api
from a3c.errors import UserError
from tests.helpers import ROOT, readme_files
from tests.memory_env import short_recall


@pytest.mark.slow  # a training run to its target
def test_train_solves_cartpole_and_its_policy_acts(tmp_path):
    result = train("CartPole-v1", "a3c", workers=2, seed=3, run_dir=str(tmp_path / "run"),
                   eval_episodes=4)  # to the preset's 475
    assert result.solved and result.run_dir == tmp_path / "run"
    assert result.summary["env_steps"] > 0 and result.summary["stop_reason"] == "target"
    assert result.checkpoint.is_file() and "solved" in result.output
    policy = load_policy(result.run_dir)
    assert policy.env == "CartPole-v1" and not policy.recurrent
    env = policy.make_env()
    obs, _ = env.reset(seed=0)
    action, state = policy.act(obs)
    assert state is None and env.action_space.contains(action)
    batch, _ = policy.act(np.stack([obs] * 5), deterministic=True)
    assert batch.shape == (5,) and len(set(batch.tolist())) == 1  # the same obs, the mode
    totals = []
    for episode in range(3):
        obs, _ = env.reset(seed=episode)
        total, done, state = 0.0, False, None
        while not done:
            action, state = policy.act(obs, state, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total, done = total + float(reward), terminated or truncated
        totals.append(total)
    # it balances the pole: a random policy plays about 22, a policy loaded wrong about as
    # little; the parameters at the moment the stop rule fires are not always the best (two
    # workers interleave differently each run: one CI run played 175, 185 and 207)
    assert sum(totals) / 3 >= 100, totals
    with pytest.raises(UserError, match="does not fit"):
        policy.act(np.zeros(3, np.float32))


@pytest.mark.slow  # a training run to its target
def test_train_takes_an_importable_callable_and_an_lstm_policy_carries_state(tmp_path):
    assert api.env_spec(short_recall) == "tests.memory_env:short_recall"
    result = train(short_recall, "a3c", workers=1, seed=2, run_dir=str(tmp_path / "run"),
                   lstm=True, target_return=0.95, target_window=100, total_steps=400_000,
                   eval_episodes=20)
    assert result.solved, result.summary
    # Recall's info says whether the answer was right: the same as its return of 1
    assert result.eval_success_rate == pytest.approx(result.eval_return)
    policy = load_policy(result.run_dir / "checkpoints")
    assert policy.recurrent
    env, right = short_recall(), 0
    for episode in range(40):
        obs, _ = env.reset(seed=episode)
        state, done = None, False
        while not done:
            action, state = policy.act(obs, state, deterministic=True)
            assert state is not None and state[0].shape == (1, policy.config.model.lstm_size)
            obs, reward, done, _, _ = env.step(action)
        right += int(reward)
    assert right >= 36  # remembered the cue (without the state: 20 of 40)


def test_train_refuses_user_errors_before_starting_anything(tmp_path):
    with pytest.raises(UserError, match="unknown setting 'envs_per_env'.*did you mean "
                                         "envs_per_worker"):
        train("CartPole-v1", envs_per_env=4, run_dir=str(tmp_path / "a"))
    with pytest.raises(UserError, match="--lr must be > 0"):
        train("CartPole-v1", lr=-1.0, run_dir=str(tmp_path / "b"))
    lock = threading.Lock()  # a lambda travels by value, but not what cannot be pickled
    with pytest.raises(UserError, match="cannot reach the worker processes: cloudpickle could "
                                        "not pickle it .*lock"):
        train(lambda: (lock, gym.make("CartPole-v1"))[1], run_dir=str(tmp_path / "c"))
    with pytest.raises(UserError, match="--algo must be one of"):
        train("CartPole-v1", "nope", run_dir=str(tmp_path / "d"))
    with pytest.raises(UserError, match="not a gymnasium id|cannot import|no family|has no"):
        train("nosuchmodule:Env", run_dir=str(tmp_path / "e"))
    assert not any(tmp_path.iterdir())  # no run folder was left behind


@pytest.mark.slow  # the README's script trains CartPole to its target
def test_the_readme_python_example_runs_as_written(tmp_path):
    """The README's train_cartpole.py, saved as a reader would and run as a script: its env
    is a function defined in the script itself, which the workers import from the file."""
    (tmp_path / "train_cartpole.py").write_text(readme_files()["train_cartpole.py"])
    proc = subprocess.run([sys.executable, "train_cartpole.py"], capture_output=True,
                          text=True, timeout=300, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = dict(line.split(": ", 1) for line in proc.stdout.splitlines() if ": " in line)
    assert lines["solved"] == "True"
    assert float(lines["greedy episode return"]) >= 200
    runs = list((tmp_path / "runs").iterdir())
    assert len(runs) == 1 and json.loads((runs[0] / "summary.json").read_text())["solved"]


def test_train_from_python_c_ships_a_lambda_env_by_value(tmp_path):
    code = ("import gymnasium as gym\nfrom a3c import train\n"
            "r = train(lambda: gym.make('CartPole-v1'), total_steps=4000, "
            f"run_dir={str(tmp_path / 'run')!r})\n"
            "print('env', r.summary['env'], 'steps', r.summary['env_steps'])\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path,
                          env={**os.environ, "A3C_CACHE": str(tmp_path / "cache")})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    words = proc.stdout.split()
    assert words[1].startswith(f"pickle:{tmp_path / 'cache' / 'envs'}/")
    assert int(words[3]) >= 4000
