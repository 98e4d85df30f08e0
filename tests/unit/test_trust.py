"""A hostile peer's forged counts (issue: the learner trusted the counts workers report):
each forgery is rejected and counted, books nothing, and the run goes on unharmed."""

from __future__ import annotations

import numpy as np
import pytest

from a3c.config.algorithms import algorithm
from a3c.wire import protocol as P
from a3c.wire.protocol import Message, ProtocolError, Stats
from envs import env_info
from learner.trust import Backing, Trust
from tests.helpers import config, grad_msg


def grads(server, steps=0, episodes=()):  # noqa: F811
    return grad_msg(tensors={"grad": np.zeros(server.rule.numel, np.float32)},
                    body=Stats(steps=steps, episodes=list(episodes)).to_body())


FORGERIES = [
    ({"steps": 1 << 40}, "claims 1099511627776 env steps"),  # ended a run as total_steps
    ({"steps": 8, "episodes": [(1e300, 8)]}, "outside this env's reward range"),  # "solved"
    ({"steps": 8, "episodes": [(500.0, 500)] * 9}, "9 episodes ended in 8 env steps"),
    ({"steps": 8, "episodes": [(600.0, 600)]}, "limit: 500"),  # CartPole-v1 ends at 500
    ({"steps": 8, "episodes": [(0.0, 0)]}, "an episode of 0 steps"),
]


@pytest.mark.parametrize("claim,why", FORGERIES)
def test_a_forged_count_is_rejected_counted_and_books_nothing(server, worker, claim, why):  # noqa: F811
    worker.hello()
    params = server.rule.params().copy()
    worker.send(grads(server, **claim))
    reply = worker.recv()
    assert reply.kind == P.ERROR and reply.body["reason"] == "counts"
    assert why in reply.body["detail"]
    c = server.counters
    assert (c.env_steps, c.episodes, c.updates, c.rejected["counts"]) == (0, 0, 0, 1)
    assert server.stop.reason is None and not server.stop.recent
    np.testing.assert_array_equal(server.rule.params(), params)
    # the same connection's honest payload is still taken
    worker.send(grads(server, steps=8, episodes=[(20.0, 20)]))
    assert worker.recv().kind == P.PARAMS
    assert (c.env_steps, c.episodes, c.updates) == (8, 1, 1)


def test_episodes_must_be_backed_by_the_steps_counted_for_their_worker(server, worker):  # noqa: F811
    """Many small payloads, each possible alone, cannot add up to more episode steps than
    the worker was counted for (plus one running episode per env when it joined)."""
    worker.hello()
    allowance = server.trust.allowance  # 2 envs x 500 steps
    assert allowance == 1000
    accepted = 0
    for _ in range(5):
        worker.send(grads(server, steps=8, episodes=[(250.0, 250)]))
        if worker.recv().kind == P.PARAMS:
            accepted += 1
    # 4 x 250 = 1000 <= 32 + 1000 steps; the fifth (1250 > 1040) is refused
    assert accepted == 4 and server.counters.rejected["counts"] == 1
    assert server.counters.episodes == 4


def test_a_stats_message_counts_no_steps_of_its_own(server, worker):  # noqa: F811
    worker.hello()
    worker.send(Message(P.STATS, run_id="run-1", body={"steps": 1 << 30}))
    reply = worker.recv()
    assert reply.body["reason"] == "counts" and server.counters.env_steps == 0


def trust_for(spec: str, algo: str = "a3c", **kw) -> Trust:
    cfg = config(env=spec, algo=algo, envs_per_worker=4, t_max=5, **kw)
    return Trust(algorithm(algo), cfg, env_info(spec, cfg.env_kwargs))


def test_rollouts_must_claim_the_steps_their_mask_shows():
    trust = trust_for("CartPole-v1", "ppo")
    mask = np.ones((5, 4), np.float32)
    mask[2, 1] = 0.0  # a reset step
    msg = Message(P.ROLLOUT, tensors={"mask": mask})
    assert trust.steps(msg, Stats(steps=19)) == 19
    for wrong in (20, 18, 1 << 40):
        with pytest.raises(ProtocolError, match="mask shows 19"):
            trust.steps(msg, Stats(steps=wrong))


def test_gradient_bounds_follow_the_algorithm_record():
    assert trust_for("CartPole-v1").steps(Message(P.GRADIENTS), Stats(steps=20)) == 20
    with pytest.raises(ProtocolError, match="at most 20"):
        trust_for("CartPole-v1").steps(Message(P.GRADIENTS), Stats(steps=21))
    # pg steps its envs until whole episodes end: bounded by their lengths
    pg = trust_for("CartPole-v1", "pg")
    assert pg.steps(Message(P.GRADIENTS), Stats(steps=400, episodes=[(99.0, 99)])) == 400
    with pytest.raises(ProtocolError, match="at most 400"):
        pg.steps(Message(P.GRADIENTS), Stats(steps=401, episodes=[(99.0, 99)]))


def test_returns_are_bounded_only_where_the_reward_range_is_known():
    acrobot = trust_for("Acrobot-v1")  # -1 or 0 per step, 500 steps at most
    acrobot.episodes(Stats(episodes=[(-500.0, 500), (0.0, 3)]), 20, Backing())
    with pytest.raises(ProtocolError, match="reward range"):
        acrobot.episodes(Stats(episodes=[(-501.0, 500)]), 20, Backing())
    with pytest.raises(ProtocolError, match="reward range"):
        acrobot.episodes(Stats(episodes=[(1.0, 10)]), 20, Backing())
    # env kwargs may change the reward (CartPole's sutton_barto_reward): then unknown
    assert env_info("CartPole-v1", {"sutton_barto_reward": True}).reward_range is None
    free = trust_for("CartPole-v1", env_kwargs={"sutton_barto_reward": True})
    free.episodes(Stats(episodes=[(-1.0, 30)]), 20, Backing())
    with pytest.raises(ProtocolError, match="reward range"):
        free.episodes(Stats(episodes=[(float("inf"), 30)]), 20, Backing())
