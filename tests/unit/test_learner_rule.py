"""The A3C update rule: a known gradient gives the expected parameters; staleness is bounded,
in every rule by the one helper."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from a3c.nn.models import actor_critic, build_model
from a3c.wire.protocol import Message
from envs import EnvInfo
from learner.a3c import A3CRule
from learner.base import clip_grad_norm
from learner.optim import Adam, SharedRMSProp
from tests.helpers import config, load_rule_class

OBS = gym.spaces.Box(-1, 1, (4,), np.float32)
ACT = gym.spaces.Discrete(2)


def make_rule(**cfg) -> A3CRule:
    torch.manual_seed(0)
    c = config(hidden=[8], **cfg)
    return A3CRule(actor_critic(OBS, ACT, hidden=[8], lstm=False, lstm_size=1), c,
                   EnvInfo(OBS, ACT, None, None))


def test_rmsprop_step_matches_the_paper_formula():
    rule = make_rule(optimizer="rmsprop", lr=0.01, rms_alpha=0.9, rms_eps=0.1,
                     lr_anneal=False, max_grad_norm=0)
    rng = np.random.default_rng(0)
    theta = rule.params().astype(np.float64).copy()
    g_avg = np.zeros_like(theta)
    for step in range(3):
        grad = rng.normal(size=rule.numel).astype(np.float32)
        result = rule.apply(grad, rule.version, progress=0.0)
        assert result.applied and rule.version == step + 1
        g_avg = 0.9 * g_avg + 0.1 * grad.astype(np.float64) ** 2
        theta = theta - 0.01 * grad / np.sqrt(g_avg + 0.1)
        np.testing.assert_allclose(rule.params(), theta, rtol=1e-5, atol=1e-6)
    # the model's own parameters moved with the flat buffer
    flat_model = torch.cat([p.detach().reshape(-1) for p in rule.model.parameters()]).numpy()
    np.testing.assert_array_equal(flat_model, rule.params())


def test_adam_matches_torch_adam():
    rng = np.random.default_rng(1)
    x = torch.tensor(rng.normal(size=50), dtype=torch.float32)
    ref = x.clone().requires_grad_(True)
    torch_adam = torch.optim.Adam([ref], lr=0.003, eps=1e-5)
    ours = Adam(50, eps=1e-5)
    for _ in range(5):
        g = torch.tensor(rng.normal(size=50), dtype=torch.float32)
        ref.grad = g.clone()
        torch_adam.step()
        ours.step(x, g, 0.003)
    torch.testing.assert_close(x, ref.detach(), rtol=1e-5, atol=1e-7)


def test_rmsprop_with_eps_outside_matches_torch_rmsprop():
    """--no-rms-eps-inside: d / (sqrt(g) + eps), torch.optim.RMSprop's form. Gradients as
    small as a CNN's on Pong (1e-4 per weight) then take steps near lr; eps 1e-5 inside the
    square root floors the denominator at 3.2e-3 and shrinks those steps many times over."""
    rng = np.random.default_rng(2)
    x0 = torch.tensor(rng.normal(size=50), dtype=torch.float32)
    ref = x0.clone().requires_grad_(True)
    torch_rms = torch.optim.RMSprop([ref], lr=7e-4, alpha=0.99, eps=1e-5)
    outside = SharedRMSProp(50, 0.99, 1e-5, eps_inside=False)
    inside = SharedRMSProp(50, 0.99, 1e-5, eps_inside=True)
    x, y = x0.clone(), x0.clone()
    for _ in range(5):
        g = torch.tensor(rng.normal(size=50) * 1e-4, dtype=torch.float32)
        ref.grad = g.clone()
        torch_rms.step()
        outside.step(x, g, 7e-4)
        inside.step(y, g, 7e-4)
    torch.testing.assert_close(x, ref.detach(), rtol=1e-5, atol=1e-7)
    assert (x - x0).abs().sum() > 10 * (y - x0).abs().sum()


@pytest.mark.parametrize("make", [lambda: SharedRMSProp(64, 0.99, 1e-5),
                                  lambda: SharedRMSProp(64, 0.99, 1e-5, eps_inside=False),
                                  lambda: Adam(64, 1e-5)])
def test_a_step_with_a_scale_is_the_step_on_the_scaled_gradient(make):
    """How the learner clips a received gradient without writing a scaled copy of it."""
    rng = np.random.default_rng(4)
    scaled, folded = make(), make()
    x = torch.tensor(rng.normal(size=64), dtype=torch.float32)
    y = x.clone()
    for _ in range(4):
        g = torch.tensor(rng.normal(size=64), dtype=torch.float32)
        scaled.step(x, g * 0.3, 1e-3)
        folded.step(y, g, 1e-3, scale=0.3)
    torch.testing.assert_close(y, x, rtol=1e-5, atol=1e-7)
    assert not torch.equal(y, torch.tensor(np.random.default_rng(4).normal(size=64),
                                           dtype=torch.float32))


def test_lr_anneals_linearly_to_zero():
    rule = make_rule(lr=0.5, lr_anneal=True, max_grad_norm=0)
    assert rule.learning_rate(0.0) == 0.5
    assert rule.learning_rate(0.5) == pytest.approx(0.25)
    assert rule.learning_rate(1.5) == 0.0
    before = rule.params().copy()
    assert rule.apply(np.ones(rule.numel, np.float32), 0, progress=1.0).applied
    np.testing.assert_array_equal(rule.params(), before)  # lr 0: no move, but a new version
    assert rule.version == 1


def test_stale_and_future_gradients_are_dropped_without_touching_the_model():
    rule = make_rule(max_staleness=2)
    grad = np.ones(rule.numel, np.float32)
    for _ in range(3):
        assert rule.apply(grad, rule.version, 0.0).applied
    before = rule.params().copy()
    stale = rule.apply(grad, 0, 0.0)  # 3 versions old
    assert not stale.applied and stale.reason == "stale" and stale.staleness == 3
    future = rule.apply(grad, rule.version + 1, 0.0)
    assert not future.applied and future.reason == "future"
    np.testing.assert_array_equal(rule.params(), before)
    assert rule.apply(grad, rule.version - 2, 0.0).applied  # at the bound: accepted


def test_clip_grad_norm_scales_to_the_bound():
    g = torch.full((4,), 3.0)  # norm 6
    assert clip_grad_norm(g, 1.5) == pytest.approx(6.0)
    assert float(torch.linalg.vector_norm(g)) == pytest.approx(1.5, rel=1e-5)
    h = torch.full((4,), 0.1)
    clip_grad_norm(h, 1.5)
    torch.testing.assert_close(h, torch.full((4,), 0.1))


def test_state_round_trip_restores_optimizer_statistics():
    a = make_rule(optimizer="rmsprop")
    for _ in range(2):
        a.apply(np.full(a.numel, 0.5, np.float32), a.version, 0.0)
    b = make_rule(optimizer="rmsprop")
    b.load_state_dict(a.state_dict())
    g = np.random.default_rng(2).normal(size=a.numel).astype(np.float32)
    a.apply(g, a.version, 0.1)
    b.apply(g, b.version, 0.1)
    np.testing.assert_array_equal(a.params(), b.params())
    assert isinstance(b.optimizer, SharedRMSProp) and b.version == a.version == 3


@pytest.mark.parametrize("algo,flat,bound", [
    ("a3c", {"max_staleness": 2}, 2),
    ("a2c", {}, 0),  # a barrier takes gradients of the current version only
    ("impala", {"max_staleness": 3}, 3),
    ("ppo", {}, 0),  # synchronous: the current version only
    ("ppo", {"asynchronous": True, "max_policy_lag": 1}, 1),
])
def test_every_rule_drops_payloads_by_one_staleness_bound(algo, flat, bound):
    """The payload kinds differ, but each rule drops what is older than its bound (or newer
    than its version) the same way, and counts what it dropped."""
    cfg = config(algo=algo, hidden=[8], **flat)
    rule = load_rule_class(algo)(build_model(cfg, OBS, ACT), cfg, EnvInfo(OBS, ACT, None, None))
    rule.version = 5
    assert rule.staleness(5 - bound, bound) == (bound, "")
    assert rule.staleness(4 - bound, bound) == (bound + 1, "stale")
    assert rule.staleness(6, bound) == (-1, "future")
    for version, lag in ((4 - bound, bound + 1), (6, -1)):
        grad = {"grad": np.zeros(rule.numel, np.float32)}  # a rollout rule never reads it
        out = rule.submit(b"w", Message("gradients", version=version, tensors=grad), 0.0,
                          {b"w"})
        assert (out.dropped, out.release, out.staleness, out.updates) == (1, [b"w"], [lag], 0)


def grad_message(grad: np.ndarray, version: int, steps: int) -> Message:
    from a3c.wire.protocol import GRADIENTS, Stats

    return Message(GRADIENTS, version=version, body=Stats(steps=steps).to_body(),
                   tensors={"grad": grad})


@pytest.mark.parametrize("max_norm", [0.0, 1.0])  # unclipped; clipped (the norm is about 8)
def test_a_received_gradient_is_applied_where_it_lies_with_the_norm_the_decoder_found(
        max_norm):
    """The gradient as decoded (a read-only view of the frame) goes to the optimizer with
    its decoded norm: the same step as copying it into the flat buffer and clipping there,
    and the frame is not written."""
    from a3c.wire.protocol import decode, encode

    received, copied = (make_rule(max_grad_norm=max_norm, lr_anneal=False) for _ in range(2))
    g = np.random.default_rng(3).normal(size=received.numel).astype(np.float32)
    frames = [bytes(memoryview(f)) for f in encode(grad_message(g, 0, 10))]
    msg = decode(frames)
    received.check(msg)
    out = received.submit(b"w", msg, 0.0, set())
    assert out.updates == 1 and out.stats["grad_norm"] == pytest.approx(
        float(np.linalg.norm(g)), rel=1e-5)
    np.testing.assert_array_equal(msg.tensors["grad"], g)  # read, never written
    copied.flat.set_grad(g)
    clip_grad_norm(copied.flat.grad, max_norm)
    copied.optimizer.step(copied.flat.data, copied.flat.grad, copied.learning_rate(0.0))
    np.testing.assert_allclose(received.params(), copied.params(), rtol=1e-6, atol=1e-7)
    assert not np.array_equal(received.params(), make_rule().params())  # it moved


def test_gradients_that_arrive_together_are_one_step_of_their_weighted_mean():
    """--apply-batch auto: held until the socket loop's flush, then one optimizer step of the
    transition-weighted mean (what a2c does with its workers' gradients); '1' steps at once."""
    batched = make_rule(apply_batch="auto", lr_anneal=False)
    one = make_rule(apply_batch="1", lr_anneal=False)
    rng = np.random.default_rng(1)
    grads = [rng.normal(size=batched.numel).astype(np.float32) for _ in range(3)]
    steps = [10, 20, 30]
    for i, (g, n) in enumerate(zip(grads, steps, strict=True)):
        out = batched.submit(f"w{i}".encode(), grad_message(g, 0, n), 0.0, set())
        assert out.updates == 0 and out.release == []  # held
    assert batched.version == 0
    out = batched.flush(0.0)
    assert out.updates == 1 and out.applied == 3 and batched.version == 1
    assert out.release == [b"w0", b"w1", b"w2"] and out.stats["apply_batch"] == 3
    mean = sum(g * (n / 60) for g, n in zip(grads, steps, strict=True))
    assert one.apply(mean.astype(np.float32), 0, 0.0).applied
    np.testing.assert_allclose(batched.params(), one.params(), rtol=1e-5, atol=1e-7)
    assert batched.flush(0.0).updates == 0  # nothing held
    # a stale gradient is dropped at once, not held
    stale = make_rule(apply_batch="auto", max_staleness=0)
    stale.version = 3
    out = stale.submit(b"w", grad_message(grads[0], 1, 10), 0.0, set())
    assert out.dropped == 1 and out.release == [b"w"] and stale.pending == []
    # '1': a step per gradient, on arrival
    out = one.submit(b"w", grad_message(grads[0], one.version, 10), 0.0, set())
    assert out.updates == 1 and out.applied == 1 and one.version == 2
