"""Observation and reward normalization (--norm-obs, --norm-reward) across many workers.

As stable-baselines3's VecNormalize: observations become ``clip((obs - mean) / sqrt(var +
1e-8), -10, 10)`` under running statistics of every observation seen, and rewards are divided
by the running standard deviation of the discounted return (``ret = gamma * ret + r`` per env,
restarted at episode ends), then clipped to +/-10. The difference is where the statistics
live, since here many processes see samples:

- **Learner-owned.** The merged statistics are part of the model (``RunningNorm``): mean and
  variance are entries of the flat parameter vector that no loss reaches (the forward pass
  reads them detached, so their gradient is 0 and no optimizer moves them), and the sample
  counts are buffers. So they reach every worker with the parameters, are saved in every
  checkpoint with the model's state, and ``a3c eval`` and ``a3c play`` use them, frozen, by
  running the model.
- **Workers send deltas.** Each worker accumulates the count, mean and M2 (sum of squared
  deviations) of what it saw since its last payload (``NormDelta``) and sends them with the
  payload (tensors ``norm_*``). The learner checks them (learner.normstats) and merges them
  into the model's statistics with the parallel form of Welford's algorithm (Chan et al.
  1979, ``merge_moments``), so the statistics are those of the union of all workers' samples
  in any order, and the next parameters carry them to every worker.

Between two replies a worker normalizes with the statistics it last received. Rewards are
normalized on the worker (the reward that reaches the loss); episode returns in the run's
metrics stay the env's own.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

NORM_EPS = 1e-8
NORM_CLIP = 10.0
# the count the statistics start from, as VecNormalize's (the initial mean 0 and variance 1
# weigh almost nothing)
NORM_PRIOR = 1e-4
# the tensors a payload carries per statistic: <kind>_n [1], <kind>_mean, <kind>_m2
OBS, RET = "norm_obs", "norm_ret"


def merge_moments(n_a: float, mean_a: np.ndarray, m2_a: np.ndarray, n_b: float,
                  mean_b: np.ndarray, m2_b: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The count, mean and M2 of the union of two sample sets (Chan et al.'s parallel
    Welford): exact for any split of the samples, in float64."""
    n = n_a + n_b
    if n_b <= 0:
        return n_a, mean_a, m2_a
    delta = mean_b - mean_a
    mean = mean_a + delta * (n_b / n)
    m2 = m2_a + m2_b + delta * delta * (n_a * n_b / n)
    return n, mean, m2


class Moments:
    """Count, mean and M2 of samples of one shape, updated by batches (float64)."""

    def __init__(self, shape: tuple[int, ...]):
        self.shape = shape
        self.reset()

    def reset(self) -> None:
        self.n = 0.0
        self.mean = np.zeros(self.shape, dtype=np.float64)
        self.m2 = np.zeros(self.shape, dtype=np.float64)

    def update(self, batch: np.ndarray) -> None:
        """Add a batch of samples [B, *shape]."""
        x = np.asarray(batch, dtype=np.float64).reshape(-1, *self.shape)
        if not len(x):
            return
        mean = x.mean(0)
        m2 = ((x - mean) ** 2).sum(0)
        self.n, self.mean, self.m2 = merge_moments(self.n, self.mean, self.m2, float(len(x)),
                                                   mean, m2)

    def tensors(self, prefix: str) -> dict[str, np.ndarray]:
        return {f"{prefix}_n": np.array([self.n]), f"{prefix}_mean": self.mean.copy(),
                f"{prefix}_m2": self.m2.copy()}


class RunningNorm(nn.Module):
    """The merged statistics inside a model: observation mean and variance (``obs_shape``)
    and the discounted return's variance, as parameters no loss reaches; counts as buffers."""

    def __init__(self, obs_shape: tuple[int, ...], norm_obs: bool, norm_reward: bool,
                 slots: np.ndarray | None = None):
        super().__init__()
        self.obs_shape = obs_shape
        # a packed Dict or Tuple observation: only these slots (its vector leaves) are
        # normalized; images, one-hot ids and the action mask pass as they are
        self.slots: torch.Tensor | None = None if slots is None else torch.from_numpy(slots)
        self.norm_obs, self.norm_reward = norm_obs, norm_reward
        if norm_obs:
            self.obs_mean = nn.Parameter(torch.zeros(obs_shape))
            self.obs_var = nn.Parameter(torch.ones(obs_shape))
            self.register_buffer("obs_count", torch.tensor(NORM_PRIOR, dtype=torch.float64))
        if norm_reward:
            self.ret_mean = nn.Parameter(torch.zeros(1))
            self.ret_var = nn.Parameter(torch.ones(1))
            self.register_buffer("ret_count", torch.tensor(NORM_PRIOR, dtype=torch.float64))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if not self.norm_obs:
            return obs
        mean, var = self.obs_mean.detach(), self.obs_var.detach()
        x = ((obs.float() - mean) / torch.sqrt(var + NORM_EPS)).clamp(-NORM_CLIP, NORM_CLIP)
        if self.slots is not None:
            x = torch.where(self.slots.to(x.device), x, obs.float())
        return x

    def reward_scale(self) -> float:
        """What rewards are multiplied by before the loss sees them."""
        return float(1.0 / np.sqrt(float(self.ret_var.detach()[0]) + NORM_EPS))

    def shape_of(self, prefix: str) -> tuple[int, ...]:
        return self.obs_shape if prefix == OBS else (1,)

    def enabled(self, prefix: str) -> bool:
        return self.norm_obs if prefix == OBS else self.norm_reward

    @torch.no_grad()
    def merge(self, prefix: str, n: float, mean: np.ndarray, m2: np.ndarray) -> None:
        """Merge one worker's delta into the statistics ``prefix`` names."""
        kind = "obs" if prefix == OBS else "ret"
        count: torch.Tensor = getattr(self, f"{kind}_count")
        p_mean: nn.Parameter = getattr(self, f"{kind}_mean")
        p_var: nn.Parameter = getattr(self, f"{kind}_var")
        n_a = float(count)
        mean_a = p_mean.detach().double().cpu().numpy()
        m2_a = p_var.detach().double().cpu().numpy() * n_a
        n_t, mean_t, m2_t = merge_moments(n_a, mean_a, m2_a, n, mean, m2)
        count.fill_(n_t)
        p_mean.copy_(torch.from_numpy(mean_t))
        p_var.copy_(torch.from_numpy(m2_t / n_t))


class NormDelta:
    """A worker's side: what it saw since its last payload, and its rewards normalized with
    the statistics it holds (its model's ``RunningNorm``)."""

    def __init__(self, norm: RunningNorm, n_envs: int, gamma: float):
        self.norm = norm
        self.gamma = gamma
        self.obs = Moments(norm.obs_shape) if norm.norm_obs else None
        self.ret = Moments((1,)) if norm.norm_reward else None
        self.returns = np.zeros(n_envs, dtype=np.float64)

    def observe(self, obs: np.ndarray) -> None:
        """Observations the envs returned [N, *obs_shape]."""
        if self.obs is not None:
            self.obs.update(obs)

    def reward(self, reward: np.ndarray, done: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Rewards of one vector step scaled for learning (reset steps carry none)."""
        if self.ret is None:
            return reward
        self.returns = self.returns * self.gamma + reward
        self.ret.update(self.returns[valid])
        self.returns[done] = 0.0
        scaled = np.clip(reward * self.norm.reward_scale(), -NORM_CLIP, NORM_CLIP)
        return scaled.astype(np.float32)

    def take(self) -> dict[str, np.ndarray]:
        """The tensors of the delta since the last call (then started afresh)."""
        out: dict[str, np.ndarray] = {}
        for prefix, m in ((OBS, self.obs), (RET, self.ret)):
            if m is not None:
                out.update(m.tensors(prefix))
                m.reset()
        return out
