"""Return estimators and losses as pure functions: numpy for returns, torch for losses.

Conventions for a rollout of T steps over N envs (arrays shaped [T, N]):
    rewards[t]      reward of step t
    values[t]       V(s_t) under the acting parameters
    next_values[t]  V of the real next observation of step t: V(s_{t+1}) inside an episode,
                    V(final observation) where the episode ended at t
    terminated[t]   1.0 where the episode reached a terminal state at t: no bootstrap
    dones[t]        1.0 where the episode ended at t for any reason (terminated or truncated)
    mask[t]         1.0 for real transitions, 0.0 for the reset step a vector env inserts after
                    an episode end (its advantage is 0 and it carries no loss)

A step cut by a time limit (truncated) or by the rollout's end bootstraps from next_values:
the state there was not terminal, so its future reward is estimated, not zero.
"""

from __future__ import annotations

import numpy as np
import torch


def discounted_scan(x: np.ndarray, carry: np.ndarray) -> np.ndarray:
    """y[t] = x[t] + carry[t] * y[t+1] backwards over the first axis, y[T] = 0: the recursion
    of GAE, V-trace and discounted returns, with ``carry`` 0 where an episode ends."""
    out = np.empty_like(x)
    last = np.zeros_like(x[0])
    for t in range(x.shape[0] - 1, -1, -1):
        last = x[t] + carry[t] * last
        out[t] = last
    return out


def gae(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray,
        terminated: np.ndarray, dones: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """Generalized advantage estimates [T, N]; ``lam=1`` gives n-step returns minus values."""
    deltas = rewards + gamma * (1.0 - terminated) * next_values - values
    return discounted_scan(deltas, gamma * lam * (1.0 - dones))


def n_step_returns(rewards: np.ndarray, next_values: np.ndarray, terminated: np.ndarray,
                   dones: np.ndarray, gamma: float) -> np.ndarray:
    """Discounted returns [T, N] bootstrapped at episode cuts and at the rollout end."""
    out = np.empty_like(rewards)
    last = next_values[-1]
    for t in range(rewards.shape[0] - 1, -1, -1):
        # Inside an episode the return continues; at an episode end it restarts from the
        # bootstrap value of the final observation (0 if terminal).
        following = np.where(dones[t] > 0, next_values[t], last)
        last = rewards[t] + gamma * (1.0 - terminated[t]) * following
        out[t] = last
    return out


def vtrace(log_rhos: np.ndarray, rewards: np.ndarray, values: np.ndarray,
           next_values: np.ndarray, terminated: np.ndarray, dones: np.ndarray, gamma: float,
           rho_bar: float = 1.0, c_bar: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """V-trace value targets and policy-gradient advantages [T, N] (Espeholt et al. 2018).

    ``log_rhos`` are log pi(a|s) - log mu(a|s): the learner's (target) policy against the
    behaviour policy that acted. ``values`` and ``next_values`` are the learner's own, in the
    layout of ``gae``. With rho_t = min(rho_bar, pi/mu) and c_t = min(c_bar, pi/mu):

        delta_t = rho_t (r_t + gamma (1 - terminated_t) V(x_{t+1}) - V(x_t))
        v_t - V(x_t) = delta_t + gamma c_t (1 - done_t) (v_{t+1} - V(x_{t+1}))
        advantage_t = rho_t (r_t + gamma (1 - terminated_t) v_{t+1} - V(x_t))

    where v_{t+1} is the next state's target inside an episode and V of the real next
    observation at an episode's end or the rollout's (a truncation bootstraps from it). On
    policy (``log_rhos`` 0, both bars >= 1) the targets are the n-step returns and the
    advantages those of ``gae`` with lambda 1.
    """
    ratio = np.exp(log_rhos)
    rhos = np.minimum(rho_bar, ratio)
    cs = np.minimum(c_bar, ratio)
    discount = gamma * (1.0 - terminated)
    deltas = rhos * (rewards + discount * next_values - values)
    acc = discounted_scan(deltas, gamma * cs * (1.0 - dones))
    following = np.concatenate([acc[1:], np.zeros_like(acc[:1])]) * (1.0 - dones)
    advantages = rhos * (rewards + discount * (next_values + following) - values)
    return values + acc, advantages


def episode_returns(rewards: np.ndarray, dones: np.ndarray, gamma: float) -> np.ndarray:
    """Discounted returns to the end of each episode [T, N], G_t = r_t + gamma G_{t+1}, cut
    where an episode ends (the vanilla policy gradient's, with no bootstrap: only steps of
    episodes that ended within the array are meaningful)."""
    return discounted_scan(rewards, gamma * (1.0 - dones))


def actor_critic_loss(logp: torch.Tensor, entropy: torch.Tensor, values: torch.Tensor,
                      advantages: torch.Tensor, returns: torch.Tensor, mask: torch.Tensor,
                      value_coef: float, entropy_coef: float
                      ) -> tuple[torch.Tensor, dict[str, float]]:
    """policy + value_coef * value - entropy_coef * entropy, averaged over real transitions.

    ``logp`` [B] (log pi(a|s) of the actions taken), ``entropy`` [B] and ``values`` [B] carry
    gradients (an action head gives the first two, a3c.nn.heads); the rest are targets. The value
    term is 0.5 * (R - V)^2, the policy term -log pi(a|s) * A with A held fixed.
    """
    count = mask.sum().clamp(min=1.0)
    policy_loss = -(logp * advantages.detach() * mask).sum() / count
    value_loss = 0.5 * ((returns.detach() - values).pow(2) * mask).sum() / count
    mean_entropy = (entropy * mask).sum() / count
    loss = policy_loss + value_coef * value_loss - entropy_coef * mean_entropy
    return loss, {"policy_loss": policy_loss.item(), "value_loss": value_loss.item(),
                  "entropy": mean_entropy.item()}


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``x`` over entries where ``mask`` is 1 (0 when nothing is masked in)."""
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


def normalize_advantages(adv: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(adv - mean) / (std + 1e-8) over the masked entries; a single entry becomes 0."""
    mean = masked_mean(adv, mask)
    var = masked_mean((adv - mean) ** 2, mask)
    return (adv - mean) / (var.sqrt() + 1e-8)


def ppo_loss(new_logp: torch.Tensor, old_logp: torch.Tensor, advantages: torch.Tensor,
             new_values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor,
             entropy: torch.Tensor, mask: torch.Tensor, *, clip_coef: float, clip_vloss: bool,
             value_coef: float, entropy_coef: float, kl_coef: float | None = None
             ) -> tuple[torch.Tensor, dict[str, float]]:
    """The PPO objective over a flat minibatch (all arguments [B]; ``mask`` 1 for real steps).

    Clipped surrogate ``max(-A r, -A clip(r, 1-c, 1+c))`` with ``r = pi/pi_old``, or, when
    ``kl_coef`` is given, the KL-penalty surrogate ``-A r + kl_coef * KL``. KL is estimated per
    sample as ``(r - 1) - log r`` (unbiased and non-negative).
    """
    log_ratio = new_logp - old_logp
    ratio = log_ratio.exp()
    kl = (ratio - 1) - log_ratio
    if kl_coef is None:
        surrogate = torch.max(-advantages * ratio,
                              -advantages * ratio.clamp(1 - clip_coef, 1 + clip_coef))
    else:
        surrogate = -advantages * ratio + kl_coef * kl
    policy_loss = masked_mean(surrogate, mask)
    v_err = (new_values - returns) ** 2
    if clip_vloss:
        clipped = old_values + (new_values - old_values).clamp(-clip_coef, clip_coef)
        v_err = torch.max(v_err, (clipped - returns) ** 2)
    value_loss = 0.5 * masked_mean(v_err, mask)
    mean_entropy = masked_mean(entropy, mask)
    loss = policy_loss + value_coef * value_loss - entropy_coef * mean_entropy
    with torch.no_grad():
        clipfrac = masked_mean(((ratio - 1).abs() > clip_coef).float(), mask)
        approx_kl = masked_mean(kl, mask)
    return loss, {"policy_loss": policy_loss.item(), "value_loss": value_loss.item(),
                  "entropy": mean_entropy.item(), "approx_kl": approx_kl.item(),
                  "clipfrac": clipfrac.item()}


def double_dqn_target(rewards: torch.Tensor, discounts: torch.Tensor,
                      next_q_online: torch.Tensor, next_q_target: torch.Tensor) -> torch.Tensor:
    """r + discount * Q_target(s', argmax_a Q_online(s', a)).

    ``rewards`` are the (n-step) discounted reward sums; ``discounts`` are gamma^n where the
    bootstrap state is not terminal (a truncated episode still bootstraps) and 0 where it is.
    """
    best = next_q_online.argmax(-1, keepdim=True)
    return rewards + discounts * next_q_target.gather(-1, best).squeeze(-1)


def q_learning_update(table: np.ndarray, states: np.ndarray, actions: np.ndarray,
                      rewards: np.ndarray, next_states: np.ndarray, terminated: np.ndarray,
                      alpha: float, gamma: float) -> None:
    """Tabular Q(s,a) += alpha (r + gamma max_a' Q(s',a') - Q(s,a)), transition by transition
    in order (a batch may visit the same pair twice), in place."""
    for s, a, r, s2, term in zip(states, actions, rewards, next_states, terminated, strict=True):
        target = r + (0.0 if term else gamma * table[s2].max())
        table[s, a] += alpha * (target - table[s, a])


def clip_scale(norm: float, max_norm: float) -> float:
    """The factor that brings a gradient of ``norm`` to at most ``max_norm`` (0: no clipping)."""
    return max_norm / (norm + 1e-6) if 0 < max_norm < norm else 1.0
