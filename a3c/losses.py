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


def gae(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray,
        terminated: np.ndarray, dones: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """Generalized advantage estimates [T, N]; ``lam=1`` gives n-step returns minus values."""
    deltas = rewards + gamma * (1.0 - terminated) * next_values - values
    carry = gamma * lam * (1.0 - dones)
    adv = np.empty_like(deltas)
    last = np.zeros_like(deltas[0])
    for t in range(deltas.shape[0] - 1, -1, -1):
        last = deltas[t] + carry[t] * last
        adv[t] = last
    return adv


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


def actor_critic_loss(logits: torch.Tensor, values: torch.Tensor, actions: torch.Tensor,
                      advantages: torch.Tensor, returns: torch.Tensor, mask: torch.Tensor,
                      value_coef: float, entropy_coef: float
                      ) -> tuple[torch.Tensor, dict[str, float]]:
    """policy + value_coef * value - entropy_coef * entropy, averaged over real transitions.

    ``logits`` [B, A] and ``values`` [B] carry gradients; the rest are targets. The value term is
    0.5 * (R - V)^2, the policy term -log pi(a|s) * A with A held fixed.
    """
    logp_all = torch.log_softmax(logits, dim=-1)
    logp = logp_all.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
    entropy = -(logp_all.exp() * logp_all).sum(-1)
    count = mask.sum().clamp(min=1.0)
    policy_loss = -(logp * advantages.detach() * mask).sum() / count
    value_loss = 0.5 * ((returns.detach() - values).pow(2) * mask).sum() / count
    mean_entropy = (entropy * mask).sum() / count
    loss = policy_loss + value_coef * value_loss - entropy_coef * mean_entropy
    return loss, {"policy_loss": policy_loss.item(), "value_loss": value_loss.item(),
                  "entropy": mean_entropy.item()}
