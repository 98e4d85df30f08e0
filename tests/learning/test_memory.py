"""``--lstm`` carries memory on every algorithm that accepts it: a3c, a2c, ppo and impala each
solve a task whose judged observation holds nothing of the answer (tests/memory_env.py),
with the defaults and only ``--lstm``; the same budget without the core stays at what a
memoryless policy can reach, so the solve is the memory's doing."""

from __future__ import annotations

import json

import pytest

from tests.helpers import cli
from tests.memory_env import Count, Recall, TMaze

RECALL = ("--env", "tests.memory_env:Recall", "--env-kwargs", '{"cues": 4, "delay": 4}')
TARGET = 0.9
# about three times the env steps each took to solve the harder Recall of
# scripts/bench_defaults.py (4 cues, 5 blank steps): a3c 107k-165k, a2c 200k, impala
# 113k-159k, ppo 57k (a solved run stops at once, so only a failing one uses it all)
BUDGET = {"a3c": 500_000, "a2c": 600_000, "ppo": 200_000, "impala": 500_000}


def train(tmp_path, algo: str, *flags: str, steps: int) -> dict:
    run_dir = tmp_path / ("lstm" if "--lstm" in flags else "mlp")
    proc = cli("launch", "--workers", "2", "--plain", "--algo", algo, "--seed", "3", *RECALL,
               "--target-return", str(TARGET), "--target-window", "100", "--total-steps",
               str(steps), "--eval-episodes", "0", "--run-dir", str(run_dir), *flags,
               timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads((run_dir / "summary.json").read_text())


@pytest.mark.parametrize("algo", sorted(BUDGET))
def test_an_lstm_solves_recall_and_a_memoryless_model_cannot(tmp_path, algo):
    s = train(tmp_path, algo, "--lstm", steps=BUDGET[algo])
    # (--eval-episodes 0: the window alone decides; the window it stopped at)
    assert s["solved"] and s["reached_window"] >= TARGET and not s["confirmations"], s
    flat = train(tmp_path, algo, steps=s["env_steps"])
    # a quarter is the best a memoryless policy can do with 4 cues (0.15: 3.5 standard
    # deviations of a mean of 100 such episodes)
    assert not flat["solved"] and flat["return_window"] <= 0.25 + 0.15, flat


def answer(env) -> int:
    """The judged action that is right in this episode."""
    if isinstance(env, Count):
        return int((env.symbols == 0).sum())
    return env.cue + 1 if isinstance(env, TMaze) else env.cue


def play(env, seed: int, wrong: bool) -> tuple[bytes, float]:
    """One episode that walks to the judged step and answers there (rightly, or not);
    the judged step's observation and the return."""
    obs, _ = env.reset(seed=seed)
    while True:
        judged = obs.tobytes()
        at_end = env.pos == env.length if isinstance(env, TMaze) else \
            env.t == (env.length if isinstance(env, Count) else env.delay + 1)
        action = 0
        if at_end:
            right = answer(env)
            action = right if not wrong else (1 + (right == 1) if isinstance(env, TMaze)
                                              else (right + 1) % env.action_space.n)
        obs, reward, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            assert at_end
            return judged, float(reward)


@pytest.mark.parametrize("env", [Recall(cues=3, delay=4), TMaze(length=5), Count(length=4)],
                         ids=["recall", "tmaze", "count"])
def test_the_memory_tasks_hide_the_answer_from_the_judged_step(env):
    """Whatever the answer, the judged step shows the same observation; the right answer
    scores 1 and a wrong one 0."""
    answers, judged = set(), set()
    for seed in range(40):
        seen, ret = play(env, seed, wrong=False)
        answers.add(answer(env))
        judged.add(seen)
        assert ret == 1.0
        assert play(env, seed, wrong=True)[1] == 0.0
    assert len(answers) > 1 and len(judged) == 1
    assert 0 < env.memoryless_best < 1
