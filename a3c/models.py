"""Actor-critic models as encoder x core x head, built from the env's spaces.

encoder: observation -> features (an MLP for vectors, one-hot + MLP for discrete states;
         the CNN for pixels plugs in at ``make_encoder``)
core:    optional LSTM over time (one ``nn.LSTMCell``: cheap to step while acting, and the
         same weights unrolled for learning)
heads:   policy logits (Discrete actions) and a state value
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from a3c.errors import UserError

State = tuple[torch.Tensor, torch.Tensor] | None


def _init(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class Encoder(nn.Module):
    """Observations to a feature vector of ``out_dim`` values."""

    out_dim: int


class MLPEncoder(Encoder):
    """Flattened vector observations through tanh layers."""

    def __init__(self, in_dim: int, hidden: list[int]):
        super().__init__()
        layers: list[nn.Module] = []
        for h in hidden:
            layers += [_init(nn.Linear(in_dim, h), math.sqrt(2)), nn.Tanh()]
            in_dim = h
        self.net = nn.Sequential(*layers)
        self.out_dim = in_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs.reshape(obs.shape[0], -1).float())


class OneHotEncoder(Encoder):
    """Discrete observations (FrozenLake states) as one-hot vectors into an MLP."""

    def __init__(self, n: int, hidden: list[int]):
        super().__init__()
        self.n = n
        self.mlp = MLPEncoder(n, hidden)
        self.out_dim = self.mlp.out_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mlp(nn.functional.one_hot(obs.reshape(-1).long(), self.n).float())


def make_encoder(obs_space: gym.Space, hidden: list[int]) -> Encoder:
    """The encoder for an observation space."""
    if isinstance(obs_space, gym.spaces.Discrete):
        return OneHotEncoder(int(obs_space.n), hidden)
    if isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) <= 2:
        return MLPEncoder(int(np.prod(obs_space.shape)), hidden)
    raise UserError(f"no encoder for observation space {obs_space} yet "
                    "(vector and discrete observations are supported)")


class ActorCritic(nn.Module):
    """Policy and value over an encoder and an optional LSTM core."""

    def __init__(self, encoder: Encoder, n_actions: int, lstm_size: int = 0):
        super().__init__()
        self.encoder = encoder
        features = encoder.out_dim
        self.core = nn.LSTMCell(features, lstm_size) if lstm_size else None
        if self.core is not None:
            nn.init.zeros_(self.core.bias_ih)
            nn.init.zeros_(self.core.bias_hh)
            features = lstm_size
        self.policy = _init(nn.Linear(features, n_actions), 0.01)
        self.value = _init(nn.Linear(features, 1), 1.0)

    @property
    def recurrent(self) -> bool:
        return self.core is not None

    def initial_state(self, n: int) -> State:
        """Zero LSTM state for ``n`` envs (None without a core)."""
        if self.core is None:
            return None
        h = self.core.hidden_size
        return torch.zeros(n, h), torch.zeros(n, h)

    def step(self, obs: torch.Tensor, state: State) -> tuple[torch.Tensor, torch.Tensor, State]:
        """One time step for a batch of envs: logits [N, A], value [N], next state."""
        x = self.encoder(obs)
        if self.core is not None:
            assert state is not None
            h, c = self.core(x, state)
            x, state = h, (h, c)
        return self.policy(x), self.value(x).squeeze(-1), state

    def unroll(self, obs: torch.Tensor, state: State,
               keep: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits [T, N, A] and values [T, N] over a rollout.

        ``state`` is the input state of step 0; after step t the state of env n is multiplied by
        ``keep[t, n]`` (0 where an episode ended), exactly as the acting loop does.
        """
        t_len, n = obs.shape[:2]
        if self.core is None:
            logits, value, _ = self.step(obs.reshape(t_len * n, *obs.shape[2:]), None)
            return logits.reshape(t_len, n, -1), value.reshape(t_len, n)
        x = self.encoder(obs.reshape(t_len * n, *obs.shape[2:])).reshape(t_len, n, -1)
        assert state is not None
        h, c = state
        outs = []
        for t in range(t_len):
            h, c = self.core(x[t], (h, c))
            outs.append(h)
            k = keep[t].unsqueeze(-1)
            h, c = h * k, c * k
        y = torch.stack(outs).reshape(t_len * n, -1)
        return (self.policy(y).reshape(t_len, n, -1), self.value(y).reshape(t_len, n))


def spaces_description(obs_space: gym.Space, action_space: gym.Space) -> dict[str, Any]:
    """A JSON-able description of the spaces, part of the model signature."""
    return {"obs": str(obs_space), "act": str(action_space)}


def build_model(obs_space: gym.Space, action_space: gym.Space, *, hidden: list[int],
                lstm: bool, lstm_size: int) -> ActorCritic:
    """The actor-critic for these spaces."""
    if not isinstance(action_space, gym.spaces.Discrete):
        raise UserError(f"action space {action_space} is not supported (Discrete actions only)")
    return ActorCritic(make_encoder(obs_space, hidden), int(action_space.n),
                       lstm_size if lstm else 0)
