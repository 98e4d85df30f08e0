"""The algorithm registry: one record per algorithm, the only place an algorithm is named.

A record says what the algorithm's workers send, which classes are its learner half (a rule
in ``learner/``) and its worker half (an agent in ``workers/``), which function builds its
model, which config groups it reads and whether its workers pipeline (compute the next
payload while the learner answers the previous one). The learner, the worker, the model
factory, the config and the CLI look algorithms up here and nowhere else.

The halves are named as ``"module:attribute"`` and imported when a process needs them, so
this module (and the launcher, the config and ``--help``, which read it) stays free of torch
and never imports ``learner/`` or ``workers/``. A new algorithm is its learner file, its
worker file (or a reused agent), its math in ``a3c/losses.py`` and one ``register`` call.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from a3c.config import ALWAYS, GROUPS
from a3c.errors import UserError
from a3c.protocol import GRADIENTS, ROLLOUT, TRANSITIONS, Stats

if TYPE_CHECKING:
    from a3c.config import TrainConfig

def _always(cfg: TrainConfig) -> bool:
    return True


def _never(cfg: TrainConfig) -> bool:
    return False


def _ppo_async(cfg: TrainConfig) -> bool:
    return cfg.ppo.asynchronous


def _ppo_sync(cfg: TrainConfig) -> bool:
    return not cfg.ppo.asynchronous


def _rollout_steps(cfg: TrainConfig, stats: Stats) -> int:
    """A gradient over one rollout: at most envs x t_max env steps."""
    return cfg.envs_per_worker * cfg.t_max


def _episode_steps(cfg: TrainConfig, stats: Stats) -> int:
    """A gradient over whole episodes: the envs stepped in lockstep until the last of them
    ended, so at most envs x (their lengths, plus one reset step each)."""
    return cfg.envs_per_worker * sum(ep.length + 1 for ep in stats.episodes)


@dataclass(frozen=True)
class Algorithm:
    """One algorithm on the transport."""

    name: str
    summary: str  # one line for --help and the README's table
    payload: str  # the message kind its workers send (GRADIENTS, ROLLOUT or TRANSITIONS)
    rule: str  # "module:Class" of its learner half, built as Class(model, cfg, env_info)
    agent: str  # "module:Class" of its worker half, built as Class(cfg, stepper, flat, slot, seed)
    model: str  # "module:function" building its model as function(cfg, obs_space, act_space)
    groups: tuple[str, ...]  # the config groups it reads besides ALWAYS
    # workers compute the next payload while the learner answers (one version of lag)
    pipelined: Callable[[TrainConfig], bool] = _always
    bootstrap_obs: bool = False  # rollouts also carry the observation after their last step
    # its steps wait at a barrier for every live worker (at most --sync-timeout)
    synchronous: Callable[[TrainConfig], bool] = _never
    # the most env steps one gradient payload may claim (rollouts and transitions show theirs
    # in their mask); see learner.trust
    max_gradient_steps: Callable[[TrainConfig, Stats], int] = _rollout_steps
    # its measured defaults (--defaults measured): settings over the dataclass defaults,
    # chosen over scripts/bench_defaults.py's suite; presets, files and flags go above them
    defaults: Mapping[str, Any] = field(default_factory=dict)

    def reads(self, group: str | None) -> bool:
        """Whether this algorithm reads the settings of ``group`` (None: the top level)."""
        return group is None or group in ALWAYS or group in self.groups


ALGORITHMS: dict[str, Algorithm] = {}


def register(algo: Algorithm) -> Algorithm:
    """Add an algorithm (its name must be new and its groups known)."""
    if algo.name in ALGORITHMS:
        raise ValueError(f"algorithm {algo.name!r} is registered twice")
    unknown = set(algo.groups) - {g.attr for g in GROUPS}
    if unknown:
        raise ValueError(f"algorithm {algo.name!r} reads unknown config groups {unknown}")
    from a3c.settings import SETTINGS

    unread = [k for k in algo.defaults if k not in SETTINGS or not algo.reads(SETTINGS[k].group)]
    if unread:
        raise ValueError(f"algorithm {algo.name!r} has defaults for settings it does not read: "
                         f"{unread}")
    ALGORITHMS[algo.name] = algo
    return algo


def algorithm(name: str) -> Algorithm:
    """The record of ``name``; a UserError naming the known ones otherwise."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise UserError(f"--algo must be one of {', '.join(ALGORITHMS)}, got {name!r}") from None


def load(path: str) -> Any:
    """The object a record names as ``"module:attribute"`` (imported now)."""
    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)


# The measured defaults (--defaults measured), chosen over scripts/bench_defaults.py's suite of
# untuned tasks; the note beside each says what decided it. Whatever they set, the dataclass
# default is the a3c-paper profile's value (a3c.presets.paper_settings).
#
# The actor-critics: Adam at 1e-3 with gradients clipped at 0.5, and rewards scaled by the
# running std of the discounted return (--norm-reward). With the paper's RMSProp (eps 0.1
# inside the square root, lr 7e-4 annealed) a3c solved none of CartPole, Acrobot, the three
# memory tasks and the pixel dot in their budgets; with RMSProp at eps 1e-5 or Adam alone
# CartPole and Acrobot still failed: the value loss of unscaled returns (about 20 against a
# policy loss of 0.3) swamped the shared encoder, and the policy's entropy stayed at 0.60 of
# 0.69. Scaling the rewards solved CartPole in 122k-140k env steps. Image frames are
# standardized (--pixel-norm frame): on the pixel dot (tests/dot_env.py) a3c then solved in
# 18 s, and with 1/255 scaling was at -0.30 of 20 after 90 s.
AC_DEFAULTS: dict[str, Any] = {"optimizer": "adam", "lr": 1e-3, "max_grad_norm": 0.5,
                               "norm_reward": True, "pixel_norm": "frame"}
# PPO: the same, at Adam's 3e-4 (SB3's and CleanRL's), GAE lambda 0.95 and 32-step rollouts
# (16 envs x 32 = CleanRL's batch of 512, in 4 minibatches of 4 epochs). With 128-step
# rollouts PPO's LSTM solved neither Recall nor the T-maze in 60 s (116k-129k env steps, the
# learner's unroll bounding it); with 32 it solved them in 57k and 35k.
PPO_DEFAULTS: dict[str, Any] = {**AC_DEFAULTS, "lr": 3e-4, "t_max": 32, "gae_lambda": 0.95}
# DQN: near the CartPole preset's (and rl-baselines3-zoo's) recipe without its short
# exploration: Adam at 5e-4, not annealed, a [256, 256] network, 3-step returns, a target
# synced every 250 learner steps, clipping at 10. The paper's RMSProp solved Acrobot but
# not CartPole (a window of 56 after 459k env steps); these solved CartPole in 161k,
# Acrobot in 61k and FrozenLake in 11k.
DQN_DEFAULTS: dict[str, Any] = {"optimizer": "adam", "lr": 5e-4, "lr_anneal": False,
                                "hidden": [256, 256], "n_step": 3, "target_update": 250,
                                "max_grad_norm": 10.0}
# Tabular Q-learning: a step size alpha of 0.1 (the paper's 7e-4 is an RMSProp rate): the
# slippery FrozenLake's training window reached 0.53 in 300k env steps, against 0.06.
QLEARN_DEFAULTS: dict[str, Any] = {"lr": 0.1}

_AC = ("model", "optim", "ac")
register(Algorithm(
    "a3c", "asynchronous advantage actor-critic: gradients applied on arrival", GRADIENTS,
    rule="learner.a3c:A3CRule", agent="workers.agents:GradientAgent",
    model="a3c.models:actor_critic_model", groups=_AC, defaults=AC_DEFAULTS))
register(Algorithm(
    "a2c", "synchronous actor-critic: one gradient per live worker, averaged", GRADIENTS,
    rule="learner.a3c:A2CRule", agent="workers.agents:GradientAgent",
    model="a3c.models:actor_critic_model", groups=_AC, pipelined=_never, synchronous=_always,
    defaults=AC_DEFAULTS))
register(Algorithm(
    "ppo", "proximal policy optimization: rollouts, epochs of clipped updates", ROLLOUT,
    rule="learner.ppo:PPORule", agent="workers.agents:RolloutAgent",
    model="a3c.models:actor_critic_model", groups=(*_AC, "ppo"), pipelined=_ppo_async,
    synchronous=_ppo_sync, defaults=PPO_DEFAULTS))
register(Algorithm(
    "impala", "IMPALA: rollouts from stale policies corrected by V-trace, asynchronous",
    ROLLOUT, rule="learner.impala:ImpalaRule", agent="workers.agents:RolloutAgent",
    model="a3c.models:actor_critic_model", groups=(*_AC, "vtrace"), bootstrap_obs=True,
    defaults=AC_DEFAULTS))
register(Algorithm(
    "pg", "vanilla policy gradient (REINFORCE) over whole episodes", GRADIENTS,
    rule="learner.a3c:A3CRule", agent="workers.pg:EpisodeAgent",
    model="a3c.models:actor_critic_model", groups=(*_AC, "pg"),
    max_gradient_steps=_episode_steps, defaults=AC_DEFAULTS))
register(Algorithm(
    "dqn", "deep Q-learning: transitions into the learner's replay, Double DQN", TRANSITIONS,
    rule="learner.dqn:DQNRule", agent="workers.agents:TransitionAgent",
    model="a3c.models:q_network_model", groups=("model", "optim", "dqn", "explore"),
    defaults=DQN_DEFAULTS))
register(Algorithm(
    "qlearn", "tabular Q-learning on a discrete state space", TRANSITIONS,
    rule="learner.dqn:QLearnRule", agent="workers.agents:TransitionAgent",
    model="a3c.models:q_table_model", groups=("optim", "explore"), defaults=QLEARN_DEFAULTS))
