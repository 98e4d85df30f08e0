"""EnvGuard and the stepper: an env that raises or returns NaN is made again, the step that
failed is no transition, its episode is dropped, and the fault is counted once per step."""

from __future__ import annotations

import numpy as np
import pytest

from a3c.acting.stepper import Stepper
from envs import EnvFault, make_vec_env
from envs.wrappers import EnvGuard, nonfinite
from tests import faulty_env


class FirstAction:
    """A stand-in model: action 0 always, no LSTM."""

    def initial_state(self, n):
        return None

    def to_env(self, actions):
        return actions


def step_all(stepper, steps):
    trs = []
    for _ in range(steps):
        trs.append(stepper.advance(np.zeros(stepper.n, dtype=np.int64), None))
    return trs


@pytest.mark.parametrize("fault, why", [("raise", "ZeroDivisionError: division by zero (in step)"),
                                        ("nan", "a reward of NaN or Inf (in step)"),
                                        ("nan_obs", "an observation holding NaN or Inf (in step)")])
def test_a_failing_step_is_made_again_masked_and_its_episode_dropped(fault, why):
    faulty_env.CALLS.update(steps=0, made=0)
    venv = make_vec_env("tests.faulty_env:Faulty", 2, {"fault": fault, "every": 7})
    made = faulty_env.CALLS["made"]
    stepper = Stepper(venv, FirstAction(), seed=0)
    trs = step_all(stepper, 40)
    faults = stepper.take_faults()
    failed_steps = [(t, i) for t, tr in enumerate(trs) for i in range(2)
                    if tr.done[i] and not tr.valid[i]]
    # 40 steps of 2 envs, minus reset steps: every 7th inner step of the process fails
    assert {w for _, w, _ in faults} == {why}
    assert sum(n for _, _, n in faults) == len(failed_steps) >= 4
    assert faulty_env.CALLS["made"] == made + len(failed_steps)  # each fault made one env again
    for t, i in failed_steps:
        assert trs[t].reward[i] == 0.0 and trs[t].done[i]
        assert not trs[t + 1].valid[i] if t + 1 < len(trs) else True  # then its reset step
    # CartPole with action 0 always falls within ~10 steps: episodes end, and none of them is
    # one a fault cut (each booked length is what the env really ran, all real transitions)
    booked = stepper.take_finished()
    assert booked and all(ep.length >= 8 for ep in booked)
    assert np.isfinite([ep.ret for ep in booked]).all()
    assert stepper.take_faults() == []  # taken once
    venv.close()


def test_an_env_whose_reset_always_fails_is_a_fault_that_names_it():
    faulty_env.CALLS.update(steps=0, made=0)
    with pytest.raises(EnvFault, match="ConnectionError: detail: port 4000 \\(in reset\\), "
                                       "4 times in a row"):
        make_vec_env("tests.faulty_env:Faulty", 1, {"fault": "reset_raises"}).reset(seed=0)


def test_an_env_that_cannot_be_made_again_is_a_fault():
    faulty_env.CALLS.update(steps=0, made=0)
    guard = EnvGuard(lambda: faulty_env.Faulty("construct_raises", every=3))
    guard.reset(seed=1)
    with pytest.raises(EnvFault, match="ZeroDivisionError.*making it again failed: "
                                       "RuntimeError: the simulator licence"):
        for _ in range(3):
            guard.step(0)


def test_a_made_again_env_is_reset_with_a_new_seed():
    seeds = []

    class Seeded(faulty_env.Faulty):
        def reset(self, *, seed=None, options=None):
            seeds.append(seed)
            return super().reset(seed=seed, options=options)

    faulty_env.CALLS.update(steps=0, made=0)
    guard = EnvGuard(lambda: Seeded("raise", every=2))
    guard.reset(seed=5)
    guard.step(0)
    obs, reward, terminated, truncated, info = guard.step(0)
    assert truncated and not terminated and reward == 0.0 and "env_error" in info
    guard.reset()
    assert seeds == [5, 5 + 7919]


def test_nonfinite_looks_inside_dicts_and_ignores_integers():
    assert nonfinite({"a": np.zeros(2), "b": (np.array([1.0, np.inf]),)})
    assert not nonfinite({"a": np.zeros(2, np.uint8), "b": 3})
    assert nonfinite(float("nan")) and not nonfinite(np.int64(4))
