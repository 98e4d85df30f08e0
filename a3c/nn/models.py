"""Models as encoder x core x head, built from the env's spaces and the algorithm.

encoder: observation -> features (an MLP for vectors, one-hot + MLP for discrete states,
         a CNN for [C, H, W] images: the A3C paper's, the Nature DQN's or MinAtar's; uint8
         pixels are scaled inside the model)
core:    optional LSTM over time (one ``nn.LSTMCell``: cheap to step while acting, and the
         same weights unrolled for learning)
heads:   policy logits and a state value (a3c, a2c, ppo); action values, optionally dueling
         (dqn); or no network at all, a table of action values (qlearn)

Every model steps the same way, ``step(obs, state) -> (scores, value, state)``, so acting
and evaluation are one loop (a3c.acting.stepper) whatever the algorithm; models whose scores are
action values set ``greedy_only``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from a3c.config.algorithms import ALGORITHMS, algorithm
from a3c.config.schema import ACTIVATIONS, CNN_KINDS, PIXEL_NORMS, TrainConfig
from a3c.errors import UserError
from a3c.nn.heads import HEAD_SPACES, ActionHead, head_kind, init_linear, make_head
from a3c.nn.normalize import RunningNorm
from envs.spaces import Leaf, PackedBox, has_vectors, is_image, mask_segments

State = tuple[torch.Tensor, torch.Tensor] | None


def configure_torch() -> None:
    """What every learner, worker and evaluation process sets before using a model: one
    intra-op thread (processes are the parallelism; more threads oversubscribe the cores),
    and denormal floats flushed to zero. Tiny gradients and activations deep in a trained
    CNN-LSTM fall into the denormal range, where x86 arithmetic is many times slower: a Pong
    model's forward and backward went from 0.33 to 0.91 ms per sample within 10 minutes of
    training without the flush, and stay at 0.32 ms with it."""
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)


class Encoder(nn.Module):
    """Observations to a feature vector of ``out_dim`` values."""

    out_dim: int


class MLPEncoder(Encoder):
    """Flattened vector observations through tanh (or ReLU) layers."""

    def __init__(self, in_dim: int, hidden: list[int], activation: type[nn.Module] = nn.Tanh):
        super().__init__()
        layers: list[nn.Module] = []
        for h in hidden:
            layers += [init_linear(nn.Linear(in_dim, h), math.sqrt(2)), activation()]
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


def _conv(c_in: int, c_out: int, k: int, s: int) -> nn.Conv2d:
    layer = nn.Conv2d(c_in, c_out, k, s)
    nn.init.orthogonal_(layer.weight, math.sqrt(2))
    assert layer.bias is not None
    nn.init.zeros_(layer.bias)
    return layer


# (channels, kernel, stride) per conv layer, then the fully connected width
CNNS = {
    "a3c": ([(16, 8, 4), (32, 4, 2)], 256),  # the A3C paper's (Mnih et al. 2016) network
    "nature": ([(32, 8, 4), (64, 4, 2), (64, 3, 1)], 512),  # the Nature DQN network
    "minatar": ([(16, 3, 1)], 128),  # the MinAtar paper's network for 10x10xC
}
assert set(CNN_KINDS) == {"auto", *CNNS}, "a3c.config.schema.CNN_KINDS names the CNNs here"


# ``frame``: the std of a nearly uniform screen (a fade, a blank frame) is floored at about
# 5 gray levels, so it is not amplified into noise
FRAME_STD_FLOOR = 0.02


class CNNEncoder(Encoder):
    """[C, H, W] uint8 (or float) images: scaled by the space's high inside the model (and with
    ``norm="frame"`` standardized per observation over C, H, W), then ReLU convolutions and one
    ReLU fully connected layer.

    Per-observation standardization is what the A3C reference code does for Atari (pytorch-a3c's
    running frame mean and std): in a game like Pong the ball is two pixels a little brighter
    than a flat background, and scaled by 1/255 alone it moves the first convolutions so little
    that the policy's gradient cannot find it for millions of steps."""

    def __init__(self, shape: tuple[int, ...], kind: str, scale: float, norm: str = "scale"):
        super().__init__()
        if norm not in PIXEL_NORMS:
            raise ValueError(f"unknown pixel norm {norm!r}")
        self.norm = norm
        convs, fc = CNNS[kind]
        layers: list[nn.Module] = []
        c = shape[0]
        for c_out, k, s in convs:
            layers += [_conv(c, c_out, k, s), nn.ReLU()]
            c = c_out
        self.convs = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            n_flat = self.convs(torch.zeros(1, *shape)).shape[1]
        self.fc = nn.Sequential(init_linear(nn.Linear(n_flat, fc), math.sqrt(2)), nn.ReLU())
        self.scale = 1.0 / scale
        self.out_dim = fc
        self.channels_last = shape[0] == 1

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.prepare(obs)
        if self.channels_last and x.device.type == "cpu":
            # One channel (every pixel actor-critic's single frame): marked channels-last,
            # oneDNN's faster convolutions take it. Measured (2026-12-19, one core, the A3C
            # CNN): the backward pass over 20 steps of 16 frames 68 ms against 110 ms, over
            # one batch of 256 frames 36 against 103 ms; forward passes unchanged. The same
            # features; the gradients agree to about 1e-3 relative (its float32 summation
            # order over the batch; float16 on the wire errs as much). Not for stacked frames
            # or MinAtar's maps: within 10 % either way there.
            x = x.to(memory_format=torch.channels_last)
        return self.fc(self.convs(x))

    def prepare(self, obs: torch.Tensor) -> torch.Tensor:
        """The network's input: scaled, and standardized per observation with ``frame``."""
        x = obs.float() * self.scale
        if self.norm == "frame":
            # two passes, the mean then the norm of the deviations: the same std as
            # torch.std_mean (to float32 rounding), whose CPU kernel took 820 against 120 us
            # on 16 frames of 84x84 (2026-12-19, one core), 5 % of a Pong worker's time
            dims = tuple(range(1, x.dim()))
            x = x - x.mean(dim=dims, keepdim=True)
            n = math.prod(x.shape[1:])
            std = torch.linalg.vector_norm(x, dim=dims, keepdim=True) / math.sqrt(max(n - 1, 1))
            x = x / std.clamp(min=FRAME_STD_FLOOR)
        return x


def cnn_kind(obs_space: gym.Space, cnn: str = "auto") -> str:
    if cnn != "auto":
        return cnn
    h, w = obs_space.shape[1:]  # type: ignore[index]
    return "minatar" if min(h, w) < 36 else "a3c"


class StructuredEncoder(Encoder):
    """A packed Dict or Tuple observation (envs.spaces.PackedBox): each leaf encoded by its
    kind (an image through the CNN, a vector as it is, Discrete and MultiDiscrete one-hot, a
    MultiBinary as it is; the action mask not at all), concatenated, then the MLP (the
    observation layout of stable-baselines3's CombinedExtractor)."""

    def __init__(self, space: PackedBox, hidden: list[int], activation: type[nn.Module],
                 cnn: str, pixel_norm: str):
        super().__init__()
        self.leaves = [leaf for leaf in space.leaves if leaf.kind != "mask"]
        if not self.leaves:
            raise UserError(f"observation space {space.structure} holds only the action mask")
        self.cnns = nn.ModuleDict()
        width = 0
        for leaf in self.leaves:
            if leaf.kind == "image":
                kind = cnn_kind(gym.spaces.Box(0, 1, leaf.shape), cnn)
                encoder = CNNEncoder(leaf.shape, kind, leaf.high, pixel_norm)
                self.cnns[leaf.name.replace(".", "__")] = encoder
                width += encoder.out_dim
            else:
                width += sum(leaf.sizes) if leaf.kind in ("discrete", "multidiscrete") \
                    else leaf.size
        self.mlp = MLPEncoder(width, hidden, activation)
        self.out_dim = self.mlp.out_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        parts = []
        for leaf in self.leaves:
            x = obs[:, leaf.offset:leaf.offset + leaf.size]
            if leaf.kind == "image":
                parts.append(self.cnns[leaf.name.replace(".", "__")](
                    x.reshape(x.shape[0], *leaf.shape)))
            elif leaf.kind in ("discrete", "multidiscrete"):
                for i, (n, start) in enumerate(zip(leaf.sizes, leaf.starts, strict=True)):
                    ids = (x[:, i].long() - start).clamp(0, n - 1)
                    parts.append(nn.functional.one_hot(ids, n).float())
            else:
                parts.append(x.float())
        return self.mlp(torch.cat(parts, -1))


MASKED = -1e9  # the logit (or action value) of an action the mask forbids: never chosen


def apply_mask(scores: torch.Tensor, obs: torch.Tensor, mask: Leaf | None) -> torch.Tensor:
    """``scores`` [B, A] with the actions the observations' mask forbids set to MASKED."""
    if mask is None:
        return scores
    allowed = obs[:, mask.offset:mask.offset + mask.size] > 0.5
    return scores.masked_fill(~allowed, MASKED)


def make_encoder(obs_space: gym.Space, hidden: list[int],
                 activation: type[nn.Module] = nn.Tanh, cnn: str = "auto",
                 pixel_norm: str = "scale") -> Encoder:
    """The encoder for an observation space."""
    if isinstance(obs_space, gym.spaces.Discrete):
        return OneHotEncoder(int(obs_space.n), hidden, activation)
    if isinstance(obs_space, PackedBox):
        return StructuredEncoder(obs_space, hidden, activation, cnn, pixel_norm)
    if is_image(obs_space):
        assert isinstance(obs_space, gym.spaces.Box)
        kind = cnn_kind(obs_space, cnn)
        high = float(np.max(obs_space.high))
        scale = high if np.isfinite(high) and high > 0 else 1.0
        try:
            return CNNEncoder(tuple(obs_space.shape), kind, scale, pixel_norm)
        except RuntimeError as e:
            raise UserError(f"the {kind} CNN does not fit observations of shape "
                            f"{obs_space.shape}: {e}") from None
    if isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) <= 2:
        return MLPEncoder(int(np.prod(obs_space.shape)), hidden, activation)
    raise UserError(f"no encoder for observation space {obs_space} (vectors, discrete "
                    "states and [C, H, W] images are supported)")


def _greedy(scores: torch.Tensor, greedy: bool = True) -> np.ndarray:
    return scores.argmax(-1).numpy()


def _same(actions: np.ndarray) -> np.ndarray:
    return actions


def _normalized(norm: RunningNorm | None, obs: torch.Tensor) -> torch.Tensor:
    return obs if norm is None else norm(obs)


class ActorCritic(nn.Module):
    """Policy and value over an encoder and an optional LSTM core; the policy is an action
    head (a3c.nn.heads) chosen by the action space. With ``norm`` the observations are
    normalized by its running statistics first (a3c.nn.normalize)."""

    greedy_only = False

    def __init__(self, encoder: Encoder, head: Callable[[int], ActionHead], lstm_size: int = 0,
                 value_encoder: Encoder | None = None, norm: RunningNorm | None = None,
                 mask: Leaf | None = None):
        super().__init__()
        self.norm = norm
        self.mask = mask  # the observation's action mask, applied to the policy's logits
        if value_encoder is not None and lstm_size:
            raise UserError("a separate value network (--no-shared-encoder) has no LSTM "
                            "variant here; drop --lstm or share the encoder")
        self.encoder = encoder
        # None: the value head reads the shared features; else its own encoder (SB3's PPO)
        self.value_encoder = value_encoder
        features = encoder.out_dim
        self.core = nn.LSTMCell(features, lstm_size) if lstm_size else None
        if self.core is not None:
            nn.init.zeros_(self.core.bias_ih)
            nn.init.zeros_(self.core.bias_hh)
            features = lstm_size
        self.policy = head(features)
        self.value = init_linear(nn.Linear(features, 1), 1.0)

    @property
    def recurrent(self) -> bool:
        return self.core is not None

    @property
    def lstm_size(self) -> int:
        """The LSTM core's hidden size (0: no core)."""
        return self.core.hidden_size if self.core is not None else 0

    def initial_state(self, n: int) -> State:
        """Zero LSTM state for ``n`` envs (None without a core)."""
        if self.core is None:
            return None
        h, device = self.core.hidden_size, self.core.weight_ih.device
        return torch.zeros(n, h, device=device), torch.zeros(n, h, device=device)

    def step(self, obs: torch.Tensor, state: State) -> tuple[torch.Tensor, torch.Tensor, State]:
        """One time step for a batch of envs: scores [N, P] (the head's distribution
        parameters: logits for discrete actions, forbidden ones at MASKED), value [N], next
        state."""
        raw, obs = obs, _normalized(self.norm, obs)
        x = self.encoder(obs)
        if self.core is not None:
            assert state is not None
            h, c = self.core(x, state)
            x, state = h, (h, c)
        v = x if self.value_encoder is None else self.value_encoder(obs)
        return (apply_mask(self.policy.scores(x), raw, self.mask), self.value(v).squeeze(-1),
                state)

    def act(self, scores: torch.Tensor, greedy: bool = False) -> np.ndarray:
        """Actions as stored [N, *action_shape]: sampled, or the mode when ``greedy``."""
        return self.policy.sample(scores, greedy).numpy()

    def to_env(self, actions: np.ndarray) -> np.ndarray:
        """What the env is given for stored actions (clipped, squashed, offset)."""
        return self.policy.to_env(actions)

    def unroll(self, obs: torch.Tensor, state: State,
               keep: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits [T, N, A] and values [T, N] over a rollout.

        ``state`` is the input state of step 0; after step t the state of env n is multiplied by
        ``keep[t, n]`` (1, or 0 where an episode ended), exactly as the acting loop does.
        """
        t_len, n = obs.shape[:2]
        if self.core is None:
            logits, value, _ = self.step(obs.reshape(t_len * n, *obs.shape[2:]), None)
            return logits.reshape(t_len, n, -1), value.reshape(t_len, n)
        raw = obs.reshape(t_len * n, *obs.shape[2:])
        x = self.encoder(_normalized(self.norm, raw)).reshape(t_len, n, -1)
        assert state is not None
        y = _lstm_segments(self.core, x, state, keep).reshape(t_len * n, -1)
        scores = apply_mask(self.policy.scores(y), raw, self.mask)
        return scores.reshape(t_len, n, -1), self.value(y).reshape(t_len, n)


def _lstm_segments(cell: nn.LSTMCell, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor],
                   keep: torch.Tensor) -> torch.Tensor:
    """The cell's outputs [T, N, H] over inputs [T, N, F] from ``state``, the state zeroed
    after every step whose ``keep`` is 0: one fused LSTM call over the episode segments.

    Each env column is cut after its steps with keep 0; the segments lie side by side, padded
    at their ends (which nothing reads), the first of each column starting from ``state`` and
    the others from zeros. The same arithmetic as stepping ``cell`` T times, in one call
    instead of T: forward and backward over 32 steps of 4-16 env columns, 1.6-4.8x faster on
    one CPU thread (the fewer the columns and the shorter the episodes, the more).
    """
    t_len, n = keep.shape
    device = x.device
    starts = torch.ones(n, t_len, dtype=torch.bool, device=device)  # column-major: [N, T]
    starts[:, 1:] = keep.t()[:, :-1] == 0
    flat = starts.reshape(-1)
    segment = flat.cumsum(0) - 1  # of every (column, step)
    first = flat.nonzero().squeeze(1)  # each segment's first (column, step)
    pos = torch.arange(n * t_len, device=device) - first[segment]
    count, length = first.numel(), int(pos.max()) + 1
    padded = x.new_zeros(length, count, x.shape[-1])
    padded[pos, segment] = x.transpose(0, 1).reshape(n * t_len, -1)
    own = segment[::t_len]  # each column's first segment
    h0, c0 = (s.new_zeros(count, cell.hidden_size).index_copy(0, own, s) for s in state)
    weights = [cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh]
    out, _, _ = torch.lstm(padded, (h0[None], c0[None]), weights, True, 1, 0.0,
                           torch.is_grad_enabled(), False, False)
    return out[pos, segment].reshape(n, t_len, -1).transpose(0, 1)


class QNetwork(nn.Module):
    """Action values over a ReLU encoder; with ``dueling``, V(s) + A(s, a) - mean_a A(s, a)."""

    greedy_only = True
    recurrent = False
    act = staticmethod(_greedy)  # action values: the best action
    to_env = staticmethod(_same)

    def __init__(self, encoder: Encoder, n_actions: int, dueling: bool = False,
                 norm: RunningNorm | None = None, mask: Leaf | None = None):
        super().__init__()
        self.norm = norm
        self.mask = mask  # the observation's action mask: forbidden actions valued MASKED
        self.encoder = encoder
        self.dueling = dueling
        self.head = init_linear(nn.Linear(encoder.out_dim, n_actions), 1.0)
        self.state_value = init_linear(nn.Linear(encoder.out_dim, 1), 1.0) if dueling else None

    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.encoder(_normalized(self.norm, obs))
        q = self.head(x)
        if self.state_value is not None:
            q = self.state_value(x) + q - q.mean(-1, keepdim=True)
        return apply_mask(q, obs, self.mask)

    def initial_state(self, n: int) -> State:
        return None

    def step(self, obs: torch.Tensor, state: State) -> tuple[torch.Tensor, torch.Tensor, State]:
        q = self.q_values(obs)
        return q, q.max(-1).values, None


class QTable(nn.Module):
    """Tabular action values for discrete states: the whole model is one [S, A] table."""

    greedy_only = True
    recurrent = False
    norm = None
    act = staticmethod(_greedy)
    to_env = staticmethod(_same)

    def __init__(self, n_states: int, n_actions: int):
        super().__init__()
        self.table = nn.Parameter(torch.zeros(n_states, n_actions))

    def initial_state(self, n: int) -> State:
        return None

    def step(self, obs: torch.Tensor, state: State) -> tuple[torch.Tensor, torch.Tensor, State]:
        q = self.table[obs.reshape(-1).long()]
        return q, q.max(-1).values, None


Model = ActorCritic | QNetwork | QTable


ACTIVATION_LAYERS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
assert set(ACTIVATIONS) == set(ACTIVATION_LAYERS), "a3c.config.schema.ACTIVATIONS names these"


def running_norm(cfg: TrainConfig, obs_space: gym.Space) -> RunningNorm | None:
    """The model's normalization statistics, where --norm-obs or --norm-reward asks."""
    m = cfg.model
    if not (m.norm_obs or m.norm_reward):
        return None
    if m.norm_obs and not has_vectors(obs_space):
        raise UserError(f"--norm-obs normalizes vector observations; {obs_space} has none "
                        "(pixels are scaled inside the model; see --pixel-norm)")
    slots = None
    if isinstance(obs_space, PackedBox):  # only the vector leaves of a Dict or Tuple
        slots = np.zeros(obs_space.shape, dtype=bool)
        for leaf in obs_space.leaves:
            if leaf.kind == "box":
                slots[leaf.offset:leaf.offset + leaf.size] = True
    return RunningNorm(tuple(obs_space.shape or ()), m.norm_obs, m.norm_reward, slots)


def actor_critic(obs_space: gym.Space, action_space: gym.Space, *, hidden: list[int],
                 lstm: bool, lstm_size: int, cnn: str = "auto", shared_encoder: bool = True,
                 pixel_norm: str = "scale", activation: str = "tanh",
                 state_dependent_std: bool = False, squash: bool = False,
                 log_std_init: float = 0.0, norm: RunningNorm | None = None) -> ActorCritic:
    """The actor-critic for these spaces."""
    act = ACTIVATION_LAYERS[activation]
    value_encoder = None if shared_encoder else make_encoder(obs_space, hidden, act, cnn,
                                                              pixel_norm)

    def head(features: int) -> ActionHead:
        return make_head(features, action_space, state_dependent_std=state_dependent_std,
                         squash=squash, log_std_init=log_std_init)

    return ActorCritic(make_encoder(obs_space, hidden, act, cnn, pixel_norm), head,
                       lstm_size if lstm else 0, value_encoder, norm,
                       mask_leaf(obs_space, action_space))


def mask_leaf(obs_space: gym.Space, action_space: gym.Space) -> Leaf | None:
    """The action-mask leaf of a packed observation space, checked against the actions."""
    mask = obs_space.mask if isinstance(obs_space, PackedBox) else None
    if mask is not None and mask.size != sum(mask_segments(action_space)):
        raise UserError(f"the observation's action_mask has {mask.size} entries; actions "
                        f"{action_space} need {sum(mask_segments(action_space))}")
    return mask


def _n_actions(algo: str, action_space: gym.Space) -> int:
    if not isinstance(action_space, gym.spaces.Discrete):
        takers = [a.name for a in ALGORITHMS.values() if MODELS[a.model].any_action]
        raise UserError(f"{algo} needs a Discrete action space, not {action_space}; "
                        f"{', '.join(takers)} also take {HEAD_SPACES} actions")
    return int(action_space.n)


# The kinds of model the algorithm records name (MODELS, below): builder(cfg, obs, act).

def actor_critic_model(cfg: TrainConfig, obs_space: gym.Space,
                       action_space: gym.Space) -> ActorCritic:
    """Policy and value heads (a3c, a2c, ppo, impala, pg)."""
    m = cfg.model
    return actor_critic(obs_space, action_space, hidden=m.hidden, lstm=m.lstm,
                        lstm_size=m.lstm_size, cnn=m.cnn, shared_encoder=m.shared_encoder,
                        pixel_norm=m.pixel_norm, activation=m.activation,
                        state_dependent_std=m.state_dependent_std, squash=m.squash,
                        log_std_init=m.log_std_init, norm=running_norm(cfg, obs_space))


def q_network_model(cfg: TrainConfig, obs_space: gym.Space, action_space: gym.Space) -> QNetwork:
    """Action values over a ReLU encoder (dqn)."""
    m = cfg.model
    if m.lstm:
        raise UserError(f"{cfg.algo} has no recurrent variant here; drop --lstm")
    return QNetwork(make_encoder(obs_space, m.hidden, nn.ReLU, m.cnn, m.pixel_norm),
                    _n_actions(cfg.algo, action_space), cfg.dqn.dueling,
                    running_norm(cfg, obs_space), mask_leaf(obs_space, action_space))


def q_table_model(cfg: TrainConfig, obs_space: gym.Space, action_space: gym.Space) -> QTable:
    """A table of action values over discrete states (qlearn)."""
    if not isinstance(obs_space, gym.spaces.Discrete):
        raise UserError(f"{cfg.algo} needs a discrete observation space, not {obs_space}")
    return QTable(int(obs_space.n), _n_actions(cfg.algo, action_space))


@dataclass(frozen=True)
class ModelKind:
    """A kind of model an algorithm record names (``Algorithm.model``)."""

    build: Callable[[TrainConfig, gym.Space, gym.Space], Model]  # (cfg, obs, act) -> model
    any_action: bool  # takes every action space the heads know, not Discrete alone


MODELS: dict[str, ModelKind] = {
    "actor_critic": ModelKind(actor_critic_model, any_action=True),
    "q_network": ModelKind(q_network_model, any_action=False),
    "q_table": ModelKind(q_table_model, any_action=False),
}


def build_model(cfg: TrainConfig, obs_space: gym.Space, action_space: gym.Space) -> Model:
    """The model ``cfg.algo`` learns, for these spaces (its record names the kind)."""
    return MODELS[algorithm(cfg.algo).model].build(cfg, obs_space, action_space)


def signature_extra(cfg: TrainConfig, obs_space: gym.Space,
                    action_space: gym.Space) -> dict[str, str]:
    """What besides parameter shapes names a model: the algorithm, the spaces and the action
    head (a squashed and a plain Gaussian have the same parameters)."""
    extra = {"algo": cfg.algo, "obs": str(obs_space), "act": str(action_space)}
    if not isinstance(action_space, gym.spaces.Discrete):
        extra["head"] = head_kind(action_space, state_dependent_std=cfg.model.state_dependent_std,
                                  squash=cfg.model.squash)
    return extra
