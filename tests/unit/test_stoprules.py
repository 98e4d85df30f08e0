"""The stop rules: a window that reaches the target asks for a confirmation (default) or
stops the run (--stop-on window); the window is judged after every booked episode."""

from __future__ import annotations

from a3c.config.schema import StopConfig
from learner.stoprules import StopRules


def rules(**kw) -> StopRules:
    cfg = StopConfig(**{"target_window": 4, "total_steps": 10_000, "eval_episodes": 10,
                        "eval_every_episodes": 2, **kw})
    return StopRules(cfg, target=100.0)


def test_the_window_rule_stops_at_the_target():
    r = rules(stop_on="window")
    for ret in (100, 100, 100):
        r.add_return(ret)
    assert r.check(0, 0) is None
    r.add_return(100)
    assert r.check(0, 0) == "target" and not r.wants_confirmation()


def test_a_window_that_crossed_inside_a_payload_is_seen():
    # one payload books five episodes; the window crossed at the fourth and fell back at the
    # fifth: judging only once per payload would never have seen it
    r = rules(stop_on="window")
    for ret in (100, 100, 100, 100, 0):
        r.add_return(ret)
    assert r.window() == 75.0
    assert r.check(0, 0) == "target"


def test_reaching_the_target_asks_for_a_confirmation_and_stops_only_if_it_passes():
    r = rules()
    for ret in (100, 100, 100, 100):
        r.add_return(ret)
    assert r.check(0, 0) is None and r.wants_confirmation()
    r.confirming = True
    assert not r.wants_confirmation()  # one at a time
    assert r.confirmed(500, [120.0] * 10, 10)
    assert r.reason == "target"
    assert r.confirmations == [{"env_steps": 500, "version": 0, "window": 100.0, "eval_mean": 120.0,
                                "episodes": 10, "passed": True}]


def test_a_failed_confirmation_waits_for_a_new_window():
    r = rules()
    for ret in (100, 100, 100, 100):
        r.add_return(ret)
    assert r.wants_confirmation()
    r.confirming = True
    assert not r.confirmed(500, [50.0] * 10, 10)
    assert r.reason is None and not r.wants_confirmation()
    for _ in range(3):  # the window is still above the target, but not a new one yet
        r.add_return(200)
        assert not r.wants_confirmation()
    r.add_return(200)  # max(target_window 4, eval_every_episodes 2) new episodes
    assert r.wants_confirmation()
    assert r.check(20_000, 0) == "total_steps"  # the budget still ends an unconfirmed run
    assert not r.wants_confirmation()


def test_a_confirmation_that_lost_episodes_runs_again_at_once():
    r = rules()
    for ret in (100, 100, 100, 100):
        r.add_return(ret)
    r.confirming = True
    assert not r.confirmed(500, [150.0] * 6, 10)  # a worker was lost with its share
    assert r.reason is None and r.wants_confirmation()
    assert r.confirmations[-1]["episodes"] == 6 and not r.confirmations[-1]["passed"]


def test_without_evaluation_episodes_the_window_decides():
    r = rules(eval_episodes=0)
    for ret in (100, 100, 100, 100):
        r.add_return(ret)
    assert r.check(0, 0) == "target"


def test_each_failed_confirmation_waits_twice_as_long():
    r = rules()  # windows of max(4, 2) = 4 episodes
    waits = []
    for _ in range(5):
        for ret in (100, 100, 100, 100):
            r.add_return(ret)
        n = 0
        while not r.wants_confirmation():
            r.add_return(100)
            n += 1
        waits.append(n)
        r.confirming = True
        r.confirmed(0, [0.0] * 10, 10)
    # the first check as the window reached the target; then 1, 2, 4, 8 windows (less the
    # 4 episodes each loop books first)
    assert waits == [0, 0, 4, 12, 28]
