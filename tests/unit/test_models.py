"""Models, flat parameter buffers, and the rollout's episode-boundary handling."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

from a3c.acting.stepper import Stepper
from a3c.nn.models import actor_critic
from a3c.nn.params import FlatParams, model_signature
from tests.helpers import CountEnv, config
from workers.a3c import A3CGradients
from workers.rollout import RolloutCollector

BOX = gym.spaces.Box(-1, 1, (5,), np.float32)
ACT = gym.spaces.Discrete(3)


@pytest.mark.parametrize("ends", ["random", "none", "every step"])
@pytest.mark.parametrize("lstm", [False, True])
def test_unroll_equals_step_loop_wherever_episodes_end(lstm, ends):
    torch.manual_seed(0)
    model = actor_critic(BOX, ACT, hidden=[16], lstm=lstm, lstm_size=8)
    t_len, n = 7, 4
    obs = torch.randn(t_len, n, 5)
    keep = {"random": (torch.rand(t_len, n) > 0.3).float(), "none": torch.ones(t_len, n),
            "every step": torch.zeros(t_len, n)}[ends]
    state = model.initial_state(n)
    if state is not None:
        state = (torch.randn(n, 8), torch.randn(n, 8))
    state0 = state
    logits_loop, values_loop = [], []
    with torch.no_grad():
        for t in range(t_len):
            lg, v, state = model.step(obs[t], state)
            logits_loop.append(lg)
            values_loop.append(v)
            if state is not None:
                state = (state[0] * keep[t, :, None], state[1] * keep[t, :, None])
        logits, values = model.unroll(obs, state0, keep)
    torch.testing.assert_close(logits, torch.stack(logits_loop))
    torch.testing.assert_close(values, torch.stack(values_loop))


def test_flat_params_keep_views_through_backward_and_match_plain_grads():
    torch.manual_seed(1)
    model = actor_critic(BOX, ACT, hidden=[8, 8], lstm=True, lstm_size=4)
    twin = actor_critic(BOX, ACT, hidden=[8, 8], lstm=True, lstm_size=4)
    twin.load_state_dict(model.state_dict())
    flat = FlatParams(model)
    obs = torch.randn(3, 2, 5)
    keep = torch.ones(3, 2)
    for m in (model, twin):
        lg, v = m.unroll(obs, m.initial_state(2), keep)
        (lg.sum() + v.pow(2).sum()).backward()
    assert flat.views_intact()
    want = torch.cat([p.grad.reshape(-1) for p in twin.parameters()])
    torch.testing.assert_close(flat.grad, want)
    flat.zero_grad()
    assert flat.views_intact() and float(flat.grad.abs().sum()) == 0.0
    # loading a flat vector moves every parameter
    new = np.random.default_rng(0).normal(size=flat.numel).astype(np.float32)
    flat.load(new)
    np.testing.assert_array_equal(
        torch.cat([p.detach().reshape(-1) for p in model.parameters()]).numpy(), new)


def test_signature_names_the_architecture():
    a = actor_critic(BOX, ACT, hidden=[8], lstm=False, lstm_size=4)
    b = actor_critic(BOX, ACT, hidden=[8], lstm=False, lstm_size=4)
    c = actor_critic(BOX, ACT, hidden=[9], lstm=False, lstm_size=4)
    assert model_signature(a) == model_signature(b) != model_signature(c)


def count_venv():
    """env 0 terminates every 3 steps; env 1 is cut by a time limit every 4 steps."""
    return gym.vector.SyncVectorEnv(
        [lambda: CountEnv(3), lambda: gym.wrappers.TimeLimit(CountEnv(100), 4)],
        autoreset_mode=AutoresetMode.NEXT_STEP)


def test_lstm_state_kept_through_reset_step_then_zeroed():
    torch.manual_seed(2)
    model = actor_critic(count_venv().single_observation_space, ACT, hidden=[8], lstm=True,
                        lstm_size=6)
    stepper = Stepper(count_venv(), model, seed=0)
    states = []
    valids = []
    for _ in range(10):
        logits, _, next_state = stepper.policy()
        tr = stepper.advance(np.zeros(2, dtype=np.int64), next_state)
        states.append(stepper.state[0].clone())
        valids.append(tr.valid.copy())
    valids = np.array(valids)
    # env 0 ends at steps 2, 6 (0-based); the steps after are reset steps
    assert valids[:, 0].tolist() == [1, 1, 1, 0, 1, 1, 1, 0, 1, 1]
    assert valids[:, 1].tolist() == [1, 1, 1, 1, 0, 1, 1, 1, 1, 0]
    for t, st in enumerate(states):
        for e in range(2):
            zero = bool(torch.all(st[e] == 0))
            assert zero == (not valids[t, e]), (t, e)  # zero exactly after a reset step
    finished = stepper.take_finished()
    assert sorted((ep.ret, ep.length) for ep in finished) == [(3.0, 3), (3.0, 3), (4.0, 4),
                                                               (4.0, 4)]
    assert all(ep.success is None for ep in finished)  # the env reports no is_success


def test_rollout_bootstraps_from_final_observation_and_masks_reset_steps():
    torch.manual_seed(3)
    venv = count_venv()
    model = actor_critic(venv.single_observation_space, ACT, hidden=[8], lstm=True, lstm_size=6)
    stepper = Stepper(venv, model, seed=0)
    ro = RolloutCollector(stepper, model, 6).collect()
    # env 1 is truncated at step 3: the stored obs of step 4 is its final observation (4.5),
    # and next_values[3] is the value computed for it, carrying the episode's LSTM state.
    assert ro.dones[3, 1] == 1 and ro.terminated[3, 1] == 0
    assert ro.obs[4, 1, 0] == 4.5 and ro.mask[4, 1] == 0
    assert ro.next_values[3, 1] == ro.values[4, 1]
    assert ro.terminated[2, 0] == 1 and ro.mask[3, 0] == 0
    assert ro.steps == int(ro.mask.sum()) == 12 - 2
    # the unrolled learning pass reproduces the acting values exactly
    logits, values = model.unroll(torch.from_numpy(ro.obs), ro.state0, torch.from_numpy(ro.mask))
    np.testing.assert_allclose(values.detach().numpy(), ro.values, rtol=1e-5, atol=1e-6)


def test_a3c_gradient_is_the_gradient_of_the_loss():
    torch.manual_seed(4)
    venv = count_venv()
    cfg = config(hidden=[8], t_max=5)
    model = actor_critic(venv.single_observation_space, ACT, hidden=[8], lstm=False, lstm_size=1)
    flat = FlatParams(model)
    ro = RolloutCollector(Stepper(venv, model, seed=0), model, 5).collect()
    tensors, stats = A3CGradients(model, flat, cfg).build(ro)
    assert set(stats) == {"policy_loss", "value_loss", "entropy"}
    grad = tensors["grad"].copy()
    assert np.isfinite(grad).all() and np.abs(grad).sum() > 0
    # a finite-difference check along a random direction
    direction = np.random.default_rng(0).normal(size=flat.numel).astype(np.float64)
    direction /= np.linalg.norm(direction)
    base = flat.numpy().astype(np.float64).copy()

    def loss_at(x):
        flat.load(x.astype(np.float32))
        from a3c.losses import actor_critic_loss, gae

        adv = gae(ro.rewards, ro.values, ro.next_values, ro.terminated, ro.dones, 0.99, 1.0)
        lg, v = model.unroll(torch.from_numpy(ro.obs), None, torch.from_numpy(ro.mask))
        lg, acts = lg.reshape(-1, 3), torch.from_numpy(ro.actions).reshape(-1)
        loss, _ = actor_critic_loss(model.policy.log_prob(lg, acts), model.policy.entropy(lg),
                                    v.reshape(-1), torch.from_numpy(adv).reshape(-1),
                                    torch.from_numpy(adv + ro.values).reshape(-1),
                                    torch.from_numpy(ro.mask).reshape(-1), 0.5, 0.01)
        return loss.item()

    eps = 1e-2
    fd = (loss_at(base + eps * direction) - loss_at(base - eps * direction)) / (2 * eps)
    assert fd == pytest.approx(float(grad @ direction), rel=2e-2, abs=1e-4)


@pytest.mark.parametrize("lstm", [False, True])
def test_a3c_gradient_from_the_acting_pass_equals_the_unrolled_one(lstm):
    """The worker keeps the acting pass's graph rather than unrolling the rollout again:
    over two rollouts in a row (the LSTM state carried from the first, episode ends and
    reset steps inside) the gradient is the unrolled one's, to float rounding."""
    cfg = config(hidden=[8], t_max=5)
    grads = {}
    for keep_graph in (False, True):
        torch.manual_seed(5)
        venv = count_venv()
        model = actor_critic(venv.single_observation_space, ACT, hidden=[8], lstm=lstm,
                             lstm_size=6)
        flat = FlatParams(model)
        collector = RolloutCollector(Stepper(venv, model, seed=0), model, 5,
                                     keep_graph=keep_graph)
        grads[keep_graph] = []
        for _ in range(2):
            ro = collector.collect()
            assert (ro.graph is not None) == keep_graph
            assert ro.mask.min() == 0  # a reset step in each rollout
            grads[keep_graph].append(A3CGradients(model, flat, cfg).build(ro)[0]["grad"].copy())
    for unrolled, acted in zip(grads[False], grads[True], strict=True):
        assert np.abs(unrolled).sum() > 0
        np.testing.assert_allclose(acted, unrolled, rtol=1e-4, atol=1e-6)


PIXELS = gym.spaces.Box(0, 255, (1, 84, 84), np.uint8)


@pytest.mark.parametrize("cnn,space", [
    ("a3c", PIXELS), ("nature", gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)),
    ("auto", gym.spaces.Box(0, 1, (4, 10, 10), np.uint8)),
])
def test_cnn_lstm_acting_path_equals_the_learning_unroll(cnn, space):
    torch.manual_seed(0)
    model = actor_critic(space, ACT, hidden=[16], lstm=True, lstm_size=256, cnn=cnn)
    t_len, n = 5, 3
    high = int(space.high.max())
    obs = torch.randint(0, high + 1, (t_len, n, *space.shape), dtype=torch.uint8)
    keep = torch.ones(t_len, n)
    keep[2, 1] = 0.0  # env 1's episode ends at step 2: its state is reset after it
    state = model.initial_state(n)
    assert state is not None and state[0].shape == (n, 256)
    state0 = state
    outs = []
    with torch.no_grad():
        for t in range(t_len):
            lg, v, state = model.step(obs[t], state)
            assert lg.shape == (n, ACT.n) and v.shape == (n,)
            outs.append((lg, v))
            state = (state[0] * keep[t, :, None], state[1] * keep[t, :, None])
        logits, values = model.unroll(obs, state0, keep)
    torch.testing.assert_close(logits, torch.stack([o[0] for o in outs]))
    torch.testing.assert_close(values, torch.stack([o[1] for o in outs]))
    # after the reset env 1 starts again from a zero state: the same as a fresh model call
    with torch.no_grad():
        fresh, _, _ = model.step(obs[3, 1:2], model.initial_state(1))
        torch.testing.assert_close(logits[3, 1:2], fresh)


def test_cnn_scales_uint8_pixels_inside_the_model():
    from a3c.nn.models import CNNEncoder, make_encoder

    enc = make_encoder(PIXELS, [16])
    assert isinstance(enc, CNNEncoder) and enc.scale == pytest.approx(1 / 255)
    minatar = make_encoder(gym.spaces.Box(0, 1, (4, 10, 10), np.uint8), [16])
    assert isinstance(minatar, CNNEncoder) and minatar.scale == 1.0
    assert [m.kernel_size for m in minatar.convs if isinstance(m, torch.nn.Conv2d)] == [(3, 3)]
    x = torch.full((2, 1, 84, 84), 255, dtype=torch.uint8)
    torch.testing.assert_close(enc(x), enc.fc(enc.convs(torch.ones(2, 1, 84, 84))))
    a3c = [m for m in enc.convs if isinstance(m, torch.nn.Conv2d)]
    assert [(m.out_channels, m.kernel_size, m.stride) for m in a3c] == [
        (16, (8, 8), (4, 4)), (32, (4, 4), (2, 2))] and enc.out_dim == 256


def test_separate_value_encoder_leaves_the_policy_alone():
    torch.manual_seed(0)
    model = actor_critic(BOX, ACT, hidden=[16], lstm=False, lstm_size=8, shared_encoder=False)
    obs = torch.randn(6, 5)
    logits, value, _ = model.step(obs, None)
    model.zero_grad()
    value.sum().backward()
    assert all(p.grad is None or not p.grad.any() for p in model.encoder.parameters())
    assert any(p.grad.abs().sum() > 0 for p in model.value_encoder.parameters())
    model.zero_grad()
    logits.sum().backward()
    assert all(p.grad is None or not p.grad.any() for p in model.value_encoder.parameters())
    from a3c.errors import UserError

    with pytest.raises(UserError, match="no LSTM variant"):
        actor_critic(BOX, ACT, hidden=[16], lstm=True, lstm_size=8, shared_encoder=False)


def test_frame_standardization_gives_each_observation_zero_mean_and_unit_std():
    from a3c.nn.models import FRAME_STD_FLOOR, make_encoder

    enc = make_encoder(PIXELS, [16], pixel_norm="frame")
    frames = torch.full((3, 1, 84, 84), 87, dtype=torch.uint8)
    frames[0, 0, :6] = 236  # Pong: a white border and a ball on the gray background
    frames[0, 0, 40:42, 10:12] = 236
    frames[1] = torch.randint(0, 256, (1, 84, 84), dtype=torch.uint8)
    frames[2, 0, 0, 0] = 88  # nearly uniform: the std floor keeps it from blowing up
    x = enc.prepare(frames)
    std, mean = torch.std_mean(frames.double() / 255, dim=(1, 2, 3), keepdim=True)
    torch.testing.assert_close(x.double(), (frames.double() / 255 - mean)
                               / std.clamp(min=FRAME_STD_FLOOR), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(x[:2].mean((1, 2, 3)), torch.zeros(2), atol=1e-5, rtol=0)
    torch.testing.assert_close(x[:2].std((1, 2, 3)), torch.ones(2), atol=1e-4, rtol=0)
    # the ball stands out from the background by 3.9 (in Pong's own frames 3.2), not 0.58
    assert x[0, 0, 40, 10] - x[0, 0, 30, 30] > 3.5
    assert x[2].abs().max() <= (1 / 255) / FRAME_STD_FLOOR + 1e-6
    assert torch.isfinite(enc(torch.zeros(2, 1, 84, 84, dtype=torch.uint8))).all()
    scaled = make_encoder(PIXELS, [16])
    torch.testing.assert_close(scaled.prepare(frames), frames.float() / 255)


def test_one_channel_frames_reach_the_convolutions_channels_last_with_the_same_result():
    """A single frame is marked channels-last for oneDNN's faster convolution backward; the
    features are the same and the gradients agree to float32 summation order."""
    import copy

    from a3c.nn.models import make_encoder

    torch.manual_seed(0)
    enc = make_encoder(PIXELS, [16], pixel_norm="frame")
    plain = copy.deepcopy(enc)
    plain.channels_last = False
    seen: list[tuple[int, ...]] = []
    enc.convs[0].register_forward_pre_hook(lambda m, args: seen.append(args[0].stride()))
    frames = torch.randint(0, 256, (64, 1, 84, 84), dtype=torch.uint8)
    out, ref = enc(frames), plain(frames)
    assert seen == [(84 * 84, 1, 84, 1)]  # channels-last: the channel stride is 1
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)
    w = torch.randn_like(out)
    (out * w).sum().backward()
    (ref * w).sum().backward()
    for p, q in zip(enc.parameters(), plain.parameters(), strict=True):
        assert p.grad is not None and q.grad is not None
        assert float((p.grad - q.grad).norm() / q.grad.norm()) < 1e-2
    stacked = make_encoder(gym.spaces.Box(0, 255, (4, 84, 84), np.uint8), [16])
    assert not stacked.channels_last


def test_the_pixel_norm_reaches_the_model_from_the_config():
    from a3c.nn.models import build_model

    cfg = config(algo="a3c", pixel_norm="frame", lstm=True, lstm_size=8)
    model = build_model(cfg, PIXELS, ACT)
    assert model.encoder.norm == "frame"
    dqn = build_model(config(algo="dqn", pixel_norm="frame"), PIXELS, ACT)
    assert dqn.encoder.norm == "frame"
