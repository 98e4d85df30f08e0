"""Models as encoder x core x head, built from the env's spaces and the algorithm.

encoder: observation -> features (an MLP for vectors, one-hot + MLP for discrete states;
         the CNN for pixels plugs in at ``make_encoder``)
core:    optional LSTM over time (one ``nn.LSTMCell``: cheap to step while acting, and the
         same weights unrolled for learning)
heads:   policy logits and a state value (a3c, a2c, ppo); action values, optionally dueling
         (dqn); or no network at all, a table of action values (qlearn)

Every model steps the same way, ``step(obs, state) -> (scores, value, state)``, so acting
and evaluation are one loop (a3c.stepper) whatever the algorithm; models whose scores are
action values set ``greedy_only``.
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
    """Flattened vector observations through tanh (or ReLU) layers."""

    def __init__(self, in_dim: int, hidden: list[int], activation: type[nn.Module] = nn.Tanh):
        super().__init__()
        layers: list[nn.Module] = []
        for h in hidden:
            layers += [_init(nn.Linear(in_dim, h), math.sqrt(2)), activation()]
            in_dim = h
        self.net = nn.Sequential(*layers)
        self.out_dim = in_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs.reshape(obs.shape[0], -1).float())


class OneHotEncoder(Encoder):
    """Discrete observations (FrozenLake states) as one-hot vectors into an MLP."""

    def __init__(self, n: int, hidden: list[int], activation: type[nn.Module] = nn.Tanh):
        super().__init__()
        self.n = n
        self.mlp = MLPEncoder(n, hidden, activation)
        self.out_dim = self.mlp.out_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mlp(nn.functional.one_hot(obs.reshape(-1).long(), self.n).float())


def make_encoder(obs_space: gym.Space, hidden: list[int],
                 activation: type[nn.Module] = nn.Tanh) -> Encoder:
    """The encoder for an observation space."""
    if isinstance(obs_space, gym.spaces.Discrete):
        return OneHotEncoder(int(obs_space.n), hidden, activation)
    if isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) <= 2:
        return MLPEncoder(int(np.prod(obs_space.shape)), hidden, activation)
    raise UserError(f"no encoder for observation space {obs_space} yet "
                    "(vector and discrete observations are supported)")


class ActorCritic(nn.Module):
    """Policy and value over an encoder and an optional LSTM core."""

    greedy_only = False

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


class QNetwork(nn.Module):
    """Action values over a ReLU encoder; with ``dueling``, V(s) + A(s, a) - mean_a A(s, a)."""

    greedy_only = True
    recurrent = False

    def __init__(self, encoder: Encoder, n_actions: int, dueling: bool = False):
        super().__init__()
        self.encoder = encoder
        self.dueling = dueling
        self.head = _init(nn.Linear(encoder.out_dim, n_actions), 1.0)
        self.state_value = _init(nn.Linear(encoder.out_dim, 1), 1.0) if dueling else None

    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.encoder(obs)
        q = self.head(x)
        if self.state_value is not None:
            q = self.state_value(x) + q - q.mean(-1, keepdim=True)
        return q

    def initial_state(self, n: int) -> State:
        return None

    def step(self, obs: torch.Tensor, state: State) -> tuple[torch.Tensor, torch.Tensor, State]:
        q = self.q_values(obs)
        return q, q.max(-1).values, None


class QTable(nn.Module):
    """Tabular action values for discrete states: the whole model is one [S, A] table."""

    greedy_only = True
    recurrent = False

    def __init__(self, n_states: int, n_actions: int):
        super().__init__()
        self.table = nn.Parameter(torch.zeros(n_states, n_actions))

    def initial_state(self, n: int) -> State:
        return None

    def step(self, obs: torch.Tensor, state: State) -> tuple[torch.Tensor, torch.Tensor, State]:
        q = self.table[obs.reshape(-1).long()]
        return q, q.max(-1).values, None


Model = ActorCritic | QNetwork | QTable


def actor_critic(obs_space: gym.Space, action_space: gym.Space, *, hidden: list[int],
                 lstm: bool, lstm_size: int) -> ActorCritic:
    """The actor-critic for these spaces."""
    return ActorCritic(make_encoder(obs_space, hidden), _n_actions(action_space),
                       lstm_size if lstm else 0)


def _n_actions(action_space: gym.Space) -> int:
    if not isinstance(action_space, gym.spaces.Discrete):
        raise UserError(f"action space {action_space} is not supported (Discrete actions only)")
    return int(action_space.n)


def build_model(cfg: Any, obs_space: gym.Space, action_space: gym.Space) -> Model:
    """The model ``cfg.algo`` learns, for these spaces (``cfg``: a TrainConfig)."""
    if cfg.algo == "qlearn":
        if not isinstance(obs_space, gym.spaces.Discrete):
            raise UserError(f"qlearn needs a discrete observation space, not {obs_space}")
        return QTable(int(obs_space.n), _n_actions(action_space))
    if cfg.algo == "dqn":
        if cfg.lstm:
            raise UserError("dqn has no recurrent variant here; drop --lstm")
        return QNetwork(make_encoder(obs_space, cfg.hidden, nn.ReLU), _n_actions(action_space),
                        cfg.dueling)
    return actor_critic(obs_space, action_space, hidden=cfg.hidden, lstm=cfg.lstm,
                        lstm_size=cfg.lstm_size)


def signature_extra(cfg: Any, obs_space: gym.Space, action_space: gym.Space) -> dict[str, Any]:
    """What besides parameter shapes names a model: the algorithm and the spaces."""
    return {"algo": cfg.algo, "obs": str(obs_space), "act": str(action_space)}
