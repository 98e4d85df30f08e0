"""n-step returns, GAE, V-trace, episode returns and the actor-critic loss against slow,
forward-walking references."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from a3c.losses import actor_critic_loss, episode_returns, gae, n_step_returns, vtrace


def make_rollout(rng: np.random.Generator, t_len: int, n: int):
    """Random rewards/values with episode ends in awkward places (first, last, consecutive)."""
    rewards = rng.normal(size=(t_len, n)).astype(np.float32)
    values = rng.normal(size=(t_len, n)).astype(np.float32)
    last_value = rng.normal(size=n).astype(np.float32)
    final_values = rng.normal(size=(t_len, n)).astype(np.float32)  # V(final obs) where ended
    terminated = np.zeros((t_len, n), np.float32)
    truncated = np.zeros((t_len, n), np.float32)
    terminated[0, 0] = 1  # first step
    truncated[-1, 1] = 1  # last step, truncated: bootstraps from V(final)
    terminated[-1, 2] = 1  # last step, terminal
    terminated[2, 3] = truncated[3, 3] = 1  # consecutive ends
    ends = rng.random((t_len, n)) < 0.15
    kind = rng.random((t_len, n)) < 0.5
    terminated = np.maximum(terminated, ends & kind).astype(np.float32)
    truncated = np.maximum(truncated, ends & ~kind).astype(np.float32) * (1 - terminated)
    dones = np.maximum(terminated, truncated)
    # next_values: V(s_{t+1}) inside an episode, V(final obs) at an end, V(s_T) at the last step
    next_values = np.concatenate([values[1:], last_value[None]], 0)
    next_values = np.where(dones > 0, final_values, next_values).astype(np.float32)
    return rewards, values, next_values, terminated, dones, truncated, last_value, final_values


def reference_returns(rewards, values, terminated, truncated, last_value, final_values, gamma):
    """Walk forward from each step summing discounted rewards until the episode or rollout
    ends, then add the bootstrap: 0 if terminal, V(final) if truncated, V(s_T) at the end."""
    t_len, n = rewards.shape
    out = np.zeros((t_len, n))
    for e in range(n):
        for t in range(t_len):
            total, discount = 0.0, 1.0
            for i in range(t, t_len):
                total += discount * rewards[i, e]
                discount *= gamma
                if terminated[i, e]:
                    break
                if truncated[i, e]:
                    total += discount * final_values[i, e]
                    break
                if i == t_len - 1:
                    total += discount * last_value[e]
            out[t, e] = total
    return out


def reference_gae(rewards, values, terminated, truncated, last_value, final_values, gamma, lam):
    """sum_k (gamma lam)^k delta_{t+k}, stopping after the step that ends the episode."""
    t_len, n = rewards.shape
    out = np.zeros((t_len, n))
    for e in range(n):
        deltas = []
        for t in range(t_len):
            if terminated[t, e]:
                nxt = 0.0
            elif truncated[t, e]:
                nxt = final_values[t, e]
            elif t == t_len - 1:
                nxt = last_value[e]
            else:
                nxt = values[t + 1, e]
            deltas.append(rewards[t, e] + gamma * nxt - values[t, e])
        for t in range(t_len):
            total, weight = 0.0, 1.0
            for i in range(t, t_len):
                total += weight * deltas[i]
                weight *= gamma * lam
                if terminated[i, e] or truncated[i, e]:
                    break
            out[t, e] = total
    return out


@pytest.mark.parametrize("seed", range(5))
def test_n_step_returns_match_forward_reference(seed):
    rng = np.random.default_rng(seed)
    r, v, nv, term, dones, trunc, last, final = make_rollout(rng, 9, 6)
    got = n_step_returns(r, nv, term, dones, 0.97)
    want = reference_returns(r, v, term, trunc, last, final, 0.97)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("lam", [0.0, 0.5, 0.95, 1.0])
def test_gae_matches_forward_reference(lam):
    rng = np.random.default_rng(int(lam * 100))
    r, v, nv, term, dones, trunc, last, final = make_rollout(rng, 11, 5)
    got = gae(r, v, nv, term, dones, 0.99, lam)
    want = reference_gae(r, v, term, trunc, last, final, 0.99, lam)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_gae_with_lambda_one_is_n_step_returns_minus_values():
    rng = np.random.default_rng(7)
    r, v, nv, term, dones, *_ = make_rollout(rng, 8, 4)
    np.testing.assert_allclose(gae(r, v, nv, term, dones, 0.9, 1.0) + v,
                               n_step_returns(r, nv, term, dones, 0.9), rtol=1e-5, atol=1e-5)


def reference_vtrace(log_rhos, rewards, values, terminated, truncated, last_value,
                     final_values, gamma, rho_bar, c_bar):
    """v_s = V(x_s) + sum_t gamma^(t-s) (prod_{s<=i<t} c_i) delta_t up to the step that ends
    the episode or the rollout, and the advantage rho_s (r_s + gamma v_{s+1} - V(x_s)), from
    the definitions in Espeholt et al. (2018), section 4."""
    t_len, n = rewards.shape
    ratio = np.exp(log_rhos)
    rho, c = np.minimum(rho_bar, ratio), np.minimum(c_bar, ratio)

    def bootstrap(t, e, targets):
        """V or v of what follows step t: nothing if terminal, V(final) if truncated."""
        if terminated[t, e]:
            return 0.0
        if truncated[t, e]:
            return final_values[t, e]
        if t == t_len - 1:
            return last_value[e]
        return targets[t + 1, e] if targets is not None else values[t + 1, e]

    vs = np.zeros((t_len, n))
    adv = np.zeros((t_len, n))
    for e in range(n):
        delta = [rho[t, e] * (rewards[t, e] + gamma * bootstrap(t, e, None) - values[t, e])
                 for t in range(t_len)]
        for s in range(t_len):
            total, weight = 0.0, 1.0
            for t in range(s, t_len):
                total += weight * delta[t]
                if terminated[t, e] or truncated[t, e]:
                    break
                weight *= gamma * c[t, e]
            vs[s, e] = values[s, e] + total
    for e in range(n):
        for s in range(t_len):
            adv[s, e] = rho[s, e] * (rewards[s, e] + gamma * bootstrap(s, e, vs) - values[s, e])
    return vs, adv


@pytest.mark.parametrize("rho_bar,c_bar", [(1.0, 1.0), (2.0, 0.5), (0.7, 1.3)])
def test_vtrace_matches_the_papers_definition(rho_bar, c_bar):
    rng = np.random.default_rng(int(rho_bar * 10 + c_bar))
    r, v, nv, term, dones, trunc, last, final = make_rollout(rng, 10, 6)
    log_rhos = rng.normal(size=r.shape).astype(np.float32)
    got_vs, got_adv = vtrace(log_rhos, r, v, nv, term, dones, 0.95, rho_bar, c_bar)
    want_vs, want_adv = reference_vtrace(log_rhos, r, v, term, trunc, last, final, 0.95,
                                         rho_bar, c_bar)
    np.testing.assert_allclose(got_vs, want_vs, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got_adv, want_adv, rtol=1e-5, atol=1e-5)


def test_vtrace_on_policy_is_n_step_returns_and_gae_with_lambda_one():
    rng = np.random.default_rng(11)
    r, v, nv, term, dones, *_ = make_rollout(rng, 9, 5)
    vs, adv = vtrace(np.zeros_like(r), r, v, nv, term, dones, 0.9)
    np.testing.assert_allclose(vs, n_step_returns(r, nv, term, dones, 0.9), rtol=1e-5,
                               atol=1e-5)
    np.testing.assert_allclose(adv, gae(r, v, nv, term, dones, 0.9, 1.0), rtol=1e-5, atol=1e-5)
    # off-policy with every ratio truncated to 0 (no trust in the behaviour's actions): the
    # targets are the values and the advantages 0
    vs, adv = vtrace(np.full_like(r, -50.0), r, v, nv, term, dones, 0.9)
    np.testing.assert_allclose(vs, v, atol=1e-6)
    np.testing.assert_allclose(adv, 0.0, atol=1e-6)


def test_episode_returns_sum_discounted_rewards_to_each_episodes_end():
    rng = np.random.default_rng(5)
    r = rng.normal(size=(12, 4)).astype(np.float32)
    dones = (rng.random((12, 4)) < 0.25).astype(np.float32)
    dones[-1, 0] = 1
    got = episode_returns(r, dones, 0.9)
    for e in range(4):
        for t in range(12):
            want, discount = 0.0, 1.0
            for i in range(t, 12):
                want += discount * r[i, e]
                discount *= 0.9
                if dones[i, e]:
                    break
            assert got[t, e] == pytest.approx(want, rel=1e-5, abs=1e-5)


def test_truncation_bootstraps_and_termination_does_not():
    # One env, one step: reward 1, V(final obs) = 10.
    r = np.ones((1, 2), np.float32)
    nv = np.full((1, 2), 10.0, np.float32)
    term = np.array([[1, 0]], np.float32)  # env 0 terminal, env 1 truncated
    dones = np.ones((1, 2), np.float32)
    np.testing.assert_allclose(n_step_returns(r, nv, term, dones, 0.5), [[1.0, 6.0]])


def test_actor_critic_loss_matches_numpy_and_ignores_masked_steps():
    rng = np.random.default_rng(3)
    b, a = 12, 3
    logits = rng.normal(size=(b, a))
    values = rng.normal(size=b)
    actions = rng.integers(0, a, size=b)
    adv = rng.normal(size=b)
    ret = rng.normal(size=b)
    mask = (rng.random(b) < 0.7).astype(np.float64)
    lt = torch.tensor(logits, requires_grad=True)
    vt = torch.tensor(values, requires_grad=True)
    lp_t = torch.log_softmax(lt, -1)
    loss, stats = actor_critic_loss(lp_t.gather(-1, torch.tensor(actions)[:, None]).squeeze(-1),
                                    -(lp_t.exp() * lp_t).sum(-1), vt, torch.tensor(adv),
                                    torch.tensor(ret), torch.tensor(mask), 0.5, 0.01)
    logp_all = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    logp = logp_all[np.arange(b), actions]
    ent = -(np.exp(logp_all) * logp_all).sum(-1)
    m = mask.sum()
    pol = -(logp * adv * mask).sum() / m
    val = 0.5 * ((ret - values) ** 2 * mask).sum() / m
    want = pol + 0.5 * val - 0.01 * (ent * mask).sum() / m
    assert loss.item() == pytest.approx(want, rel=1e-9)
    assert stats["policy_loss"] == pytest.approx(pol, rel=1e-9)
    assert stats["value_loss"] == pytest.approx(val, rel=1e-9)
    loss.backward()
    # masked samples get no gradient; the advantage is a constant (no gradient through it)
    assert np.all(lt.grad.numpy()[mask == 0] == 0)
    assert np.all(vt.grad.numpy()[mask == 0] == 0)
