"""Numerics of PPO, DQN and tabular Q-learning against slow references; the A2C and PPO
barriers; PPO's learner over real rollouts."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

from a3c.acting.stepper import Stepper
from a3c.losses import double_dqn_target, normalize_advantages, ppo_loss, q_learning_update
from a3c.nn.models import build_model
from a3c.nn.params import FlatParams
from a3c.wire.protocol import GRADIENTS, ROLLOUT, Message, Stats
from envs import EnvInfo
from learner.a3c import A2CRule
from learner.base import Barrier
from learner.ppo import PPORule
from tests.helpers import CountEnv, config
from workers.agents import GradientAgent, RolloutAgent

RNG = np.random.default_rng(0)


def test_ppo_clipped_loss_matches_numpy():
    b = 50
    new_logp, old_logp = RNG.normal(size=b) * 0.3, RNG.normal(size=b) * 0.3
    adv, returns = RNG.normal(size=b), RNG.normal(size=b)
    new_v, old_v = RNG.normal(size=b), RNG.normal(size=b)
    ent, mask = RNG.random(b), (RNG.random(b) < 0.8).astype(float)
    t = [torch.tensor(x) for x in (new_logp, old_logp, adv, new_v, old_v, returns, ent, mask)]
    for clip_vloss in (False, True):
        loss, stats = ppo_loss(*t, clip_coef=0.2, clip_vloss=clip_vloss, value_coef=0.5,
                               entropy_coef=0.01)
        ratio = np.exp(new_logp - old_logp)
        pg = np.maximum(-adv * ratio, -adv * np.clip(ratio, 0.8, 1.2))
        v = (new_v - returns) ** 2
        if clip_vloss:
            v = np.maximum(v, (old_v + np.clip(new_v - old_v, -0.2, 0.2) - returns) ** 2)
        m = mask.sum()
        want = ((pg * mask).sum() + 0.5 * 0.5 * (v * mask).sum() - 0.01 * (ent * mask).sum()) / m
        assert loss.item() == pytest.approx(want, rel=1e-9)
        assert stats["clipfrac"] == pytest.approx(((np.abs(ratio - 1) > 0.2) * mask).sum() / m)
        kl = (ratio - 1) - np.log(ratio)
        assert stats["approx_kl"] == pytest.approx((kl * mask).sum() / m)
    loss, _ = ppo_loss(*t, clip_coef=0.2, clip_vloss=False, value_coef=0.0, entropy_coef=0.0,
                       kl_coef=3.0)
    assert loss.item() == pytest.approx(((-adv * ratio + 3.0 * kl) * mask).sum() / m, rel=1e-9)


def test_advantage_normalization_is_safe_for_one_sample():
    out = normalize_advantages(torch.tensor([3.7]), torch.tensor([1.0]))
    assert torch.isfinite(out).all() and out.item() == 0.0
    x = torch.tensor([1.0, 2.0, 3.0, 100.0])
    out = normalize_advantages(x, torch.tensor([1.0, 1.0, 1.0, 0.0]))
    torch.testing.assert_close(out[:3], torch.tensor([-1.2247, 0.0, 1.2247]), atol=1e-4,
                               rtol=0)


def test_double_dqn_target_uses_the_online_argmax_and_target_values():
    rewards = torch.tensor([1.0, 2.0, 0.5])
    discounts = torch.tensor([0.99, 0.0, 0.99 ** 3])  # plain, terminal, 3-step truncated
    online = torch.tensor([[1.0, 5.0], [9.0, 1.0], [0.0, -1.0]])
    target = torch.tensor([[10.0, 20.0], [30.0, 40.0], [7.0, 100.0]])
    want = [1 + 0.99 * 20.0, 2.0, 0.5 + 0.99 ** 3 * 7.0]
    torch.testing.assert_close(double_dqn_target(rewards, discounts, online, target),
                               torch.tensor(want))


def test_tabular_update_matches_a_slow_reference_with_repeats():
    table = RNG.normal(size=(5, 3))
    ref = table.copy()
    s = np.array([0, 1, 0, 4, 0])
    a = np.array([2, 0, 2, 1, 2])  # (0, 2) three times: order matters
    r = RNG.normal(size=5)
    s2 = np.array([1, 0, 3, 4, 1])
    term = np.array([False, False, True, True, False])
    q_learning_update(table, s, a, r, s2, term, 0.5, 0.9)
    for i in range(5):
        target = r[i] + (0 if term[i] else 0.9 * ref[s2[i]].max())
        ref[s[i], a[i]] = ref[s[i], a[i]] + 0.5 * (target - ref[s[i], a[i]])
    np.testing.assert_allclose(table, ref)


def test_barrier_goes_on_without_a_missing_worker():
    b = Barrier(timeout=5.0)
    live = {b"w1", b"w2"}
    b.add(b"w1", "g1", now=100.0)
    assert not b.due(live, now=104.9)  # still waiting for w2
    assert b.due(live, now=105.0)  # the deadline passed
    assert b.take() == {b"w1": "g1"} and not b.due(live, now=200.0)
    b.add(b"w1", "x", now=300.0)
    b.add(b"w2", "y", now=300.1)
    assert b.due(live, now=300.1)  # everyone is in: no need to wait


def test_barrier_holds_the_first_step_for_the_expected_workers_and_orders_by_slot():
    b = Barrier(timeout=5.0)
    b.expected = 2
    b.add(b"late", "g-late", now=100.0)
    assert not b.due({b"late"}, now=101.0)  # one joined of the two launch started: wait
    b.add(b"early", "g-early", now=101.5)
    assert b.due({b"late", b"early"}, now=101.5)
    slots = {b"early": 0, b"late": 1}
    assert list(b.take(slots.__getitem__)) == [b"early", b"late"]  # slot order, not arrival
    # once the expected workers came, a barrier goes on with whoever is live
    b.add(b"early", "x", now=200.0)
    assert b.due({b"early"}, now=200.0)
    # if they never all come, the first step waits at most the timeout, and only once
    b = Barrier(timeout=5.0)
    b.expected = 3
    b.add(b"a", "g", now=10.0)
    assert not b.due({b"a"}, now=14.9) and b.due({b"a"}, now=15.0)
    b.take()
    b.add(b"a", "g", now=20.0)
    assert b.due({b"a"}, now=20.0)


def test_a2c_sums_in_slot_order_whatever_the_arrival_order():
    """Float sums depend on their order ((a + b) + c != (c + b) + a); a step sums its
    members in slot order, so the arrival order cannot change a parameter's last bit."""
    cfg = config(algo="a2c", hidden=[8], lr=0.05, lr_anneal=False, max_grad_norm=0.0)
    space, act = venv().single_observation_space, gym.spaces.Discrete(2)
    workers = (b"x", b"y", b"z")
    torch.manual_seed(0)
    numel = A2CRule(build_model(cfg, space, act), cfg, EnvInfo(space, act, None, None)).numel
    rng = np.random.default_rng(0)
    grads = {w: (rng.normal(size=numel) * scale).astype(np.float32)
             for w, scale in zip(workers, (1e4, 1e-3, 1e2), strict=True)}
    naive = {order: sum((grads[w] / 3 for w in order), np.zeros(numel, np.float32)).tobytes()
             for order in ((b"x", b"y", b"z"), (b"z", b"y", b"x"))}
    assert len(set(naive.values())) == 2  # summed in arrival order, the bits would differ
    results = set()
    for order in ((b"x", b"y", b"z"), (b"z", b"y", b"x"), (b"y", b"z", b"x")):
        torch.manual_seed(0)
        rule = A2CRule(build_model(cfg, space, act), cfg, EnvInfo(space, act, None, None))
        rule.slot_of = {b"x": 0, b"y": 1, b"z": 2}.__getitem__
        for w in order:
            rule.submit(w, Message(GRADIENTS, version=0, tensors={"grad": grads[w]},
                                   body=Stats(steps=4).to_body()), 0.0, set(workers))
        assert rule.version == 1
        results.add(rule.params().tobytes())
    assert len(results) == 1


def venv(n: int = 3):
    return gym.vector.SyncVectorEnv(
        [lambda: CountEnv(3), lambda: gym.wrappers.TimeLimit(CountEnv(100), 4)] * (n // 2)
        + [lambda: CountEnv(5)] * (n % 2), autoreset_mode=AutoresetMode.NEXT_STEP)


def test_a2c_averaged_step_equals_one_batched_update_on_the_union():
    cfg = config(algo="a2c", hidden=[8], t_max=6, lr=0.05, lr_anneal=False,
                      max_grad_norm=0.0, entropy_coef=0.01)
    space, act = venv().single_observation_space, gym.spaces.Discrete(2)
    torch.manual_seed(0)
    workers = []
    for seed in (1, 2):
        model = build_model(cfg, space, act)
        flat = FlatParams(model)
        workers.append((model, flat, Stepper(venv(3 if seed == 1 else 2), model, seed)))
    learner_model = build_model(cfg, space, act)
    rule = A2CRule(learner_model, cfg, EnvInfo(space, act, None, None))
    for _, flat, _ in workers:
        flat.load(rule.params())
    rollouts, payloads = [], []
    for _, flat, stepper in workers:
        agent = GradientAgent(cfg, stepper, flat, 0, 0)
        ro = agent.collector.collect()
        rollouts.append({k: getattr(ro, k).copy() for k in (
            "obs", "actions", "rewards", "values", "next_values", "terminated", "dones",
            "mask")})
        tensors, _ = agent.builder.build(ro)
        payloads.append((tensors["grad"].copy(), ro.steps))
    live = {b"a", b"b"}
    out = rule.submit(b"a", Message(GRADIENTS, version=0, tensors={"grad": payloads[0][0]},
                                    body=Stats(steps=payloads[0][1]).to_body()), 0.0, live)
    assert out.release == [] and rule.version == 0  # held until b's gradient
    out = rule.submit(b"b", Message(GRADIENTS, version=0, tensors={"grad": payloads[1][0]},
                                    body=Stats(steps=payloads[1][1]).to_body()), 0.0, live)
    assert sorted(out.release) == [b"a", b"b"] and rule.version == 1 and out.updates == 1
    # the same step from one batched update on the union of both workers' data
    from workers.a3c import A3CGradients
    from workers.rollout import Rollout

    ref_model = build_model(cfg, space, act)
    ref_rule = A2CRule(ref_model, cfg, EnvInfo(space, act, None, None))
    ref_rule.flat.load(workers[0][1].numpy())
    union = {k: np.concatenate([r[k] for r in rollouts], axis=1) for k in rollouts[0]}
    ro = Rollout(**union, state0=None, steps=int(union["mask"].sum()), logp=union["mask"] * 0)
    A3CGradients(ref_model, ref_rule.flat, cfg).build(ro)  # leaves the gradient in the buffer
    ref_rule.step(0.0)
    np.testing.assert_allclose(rule.params(), ref_rule.params(), rtol=1e-5, atol=1e-6)
    # a gradient computed before that step is dropped, and its sender answered at once
    late = rule.submit(b"a", Message(GRADIENTS, version=0, tensors={"grad": payloads[0][0]},
                                     body=Stats(steps=1).to_body()), 0.0, live)
    assert late.dropped == 1 and late.release == [b"a"] and rule.version == 1


def test_a2c_step_goes_on_without_a_silent_worker_after_sync_timeout():
    cfg = config(algo="a2c", hidden=[8], sync_timeout=0.2)
    space, act = venv().single_observation_space, gym.spaces.Discrete(2)
    rule = A2CRule(build_model(cfg, space, act), cfg, EnvInfo(space, act, None, None))
    live = {b"a", b"dead"}
    grad = np.ones(rule.numel, np.float32)
    out = rule.submit(b"a", Message(GRADIENTS, tensors={"grad": grad},
                                    body=Stats(steps=4).to_body()), 0.0, live)
    assert out.release == [] and rule.tick(time.monotonic(), live, 0.0).release == []
    time.sleep(0.25)
    out = rule.tick(time.monotonic(), live, 0.0)
    assert out.release == [b"a"] and out.missed == 1 and rule.version == 1


@pytest.mark.parametrize("lstm", [False, True])
def test_ppo_learns_from_real_rollouts_with_first_ratio_one(lstm):
    cfg = config(algo="ppo", hidden=[8], lstm=lstm, lstm_size=6, t_max=7, epochs=2,
                      minibatches=2, optimizer="adam", lr=1e-3)
    space, act = venv().single_observation_space, gym.spaces.Discrete(2)
    torch.manual_seed(0)
    rule = PPORule(build_model(cfg, space, act), cfg, EnvInfo(space, act, None, None))
    model = build_model(cfg, space, act)
    flat = FlatParams(model)
    flat.load(rule.params())
    agent = RolloutAgent(cfg, Stepper(venv(3), model, 0), flat, 0, 0)
    tensors, _, steps = agent.produce(None)
    msg = Message(ROLLOUT, version=0, tensors={k: np.ascontiguousarray(v) for k, v in
                                               tensors.items()})
    rule.check(msg)
    # before any update the learner's recomputed log-probs equal the behaviour ones
    cat = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in tensors.items()}
    with torch.no_grad():
        if lstm:
            logits, values = rule.ac.unroll(cat["obs"], (cat["h0"], cat["c0"]), cat["mask"])
        else:
            logits, values, _ = rule.ac.step(cat["obs"].reshape(-1, 1), None)
            logits, values = logits.reshape(7, 3, 2), values.reshape(7, 3)
    logp = torch.log_softmax(logits, -1).gather(-1, cat["actions"][..., None]).squeeze(-1)
    torch.testing.assert_close(logp, cat["logp"], atol=1e-5, rtol=0)
    torch.testing.assert_close(values, cat["values"], atol=1e-5, rtol=0)
    before = rule.params().copy()
    out = rule.submit(b"w", msg, 0.0, {b"w"})
    assert out.release == [b"w"] and rule.version == 1 and out.updates == 1
    assert not np.array_equal(before, rule.params())
    assert np.isfinite(rule.params()).all()
    assert out.stats["clipfrac"] >= 0 and out.stats["approx_kl"] >= 0


def test_async_ppo_drops_rollouts_beyond_the_policy_lag():
    cfg = config(algo="ppo", hidden=[8], asynchronous=True, max_policy_lag=1, t_max=3)
    space, act = venv().single_observation_space, gym.spaces.Discrete(2)
    rule = PPORule(build_model(cfg, space, act), cfg, EnvInfo(space, act, None, None))
    model = build_model(cfg, space, act)
    agent = RolloutAgent(cfg, Stepper(venv(2), model, 0), FlatParams(model), 0, 0)
    tensors, _, _ = agent.produce(None)
    tensors = {k: np.ascontiguousarray(v) for k, v in tensors.items()}
    for version, used in ((5, True), (4, True), (3, False), (6, False)):
        rule.version = 5  # learning bumps it
        out = rule.submit(b"w", Message(ROLLOUT, version=version, tensors=tensors), 0.0, {b"w"})
        assert out.release == [b"w"]
        assert (out.updates, out.dropped) == ((1, 0) if used else (0, 1))


def test_dqn_checkpoint_restores_target_published_params_and_replay():
    from learner.dqn import DQNRule
    from workers.agents import TransitionAgent

    cfg = config(algo="dqn", hidden=[8], t_max=8, learning_starts=10, batch_size=8,
                      replay_ratio=4.0, param_interval=2, target_update=3,
                      checkpoint_replay=True, buffer_size=500)
    space, act = venv().single_observation_space, gym.spaces.Discrete(2)
    torch.manual_seed(0)
    info = EnvInfo(space, act, None, None)
    a = DQNRule(build_model(cfg, space, act), cfg, info)
    model = build_model(cfg, space, act)
    agent = TransitionAgent(cfg, Stepper(venv(3), model, 0), FlatParams(model), 0, 0)
    for _ in range(5):
        tensors, _, _ = agent.produce(None)
        msg = Message("transitions", tensors={k: v.copy() for k, v in tensors.items()})
        a.check(msg)
        a.submit(b"w", msg, 0.1, {b"w"})
    assert a.learner_steps > 0 and a.version == a.learner_steps // 2
    import io

    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    state = torch.load(io.BytesIO(buf.getvalue()), weights_only=True)
    b = DQNRule(build_model(cfg, space, act), cfg, info)
    b.load_state_dict(state)
    assert len(b.replay) == len(a.replay) and b.version == a.version
    np.testing.assert_array_equal(b.params(), a.params())
    for pa, pb in zip(a.target.parameters(), b.target.parameters(), strict=True):
        torch.testing.assert_close(pa, pb)
    # the restored rule learns from where the other one was
    tensors, _, _ = agent.produce(None)
    msg = Message("transitions", tensors={k: v.copy() for k, v in tensors.items()})
    a.replay.rng = np.random.default_rng(9)
    b.replay.rng = np.random.default_rng(9)
    torch.manual_seed(1)
    a.submit(b"w", msg, 0.2, {b"w"})
    b.submit(b"w", msg, 0.2, {b"w"})
    np.testing.assert_allclose(a.flat.numpy(), b.flat.numpy(), rtol=1e-6, atol=1e-7)
