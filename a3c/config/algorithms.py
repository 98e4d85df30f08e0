"""The algorithm registry: one record per algorithm, the only place an algorithm is named.

A record says what the algorithm's workers send, which classes are its learner half (a rule
in ``learner/``) and its worker half (an agent in ``workers/``), which kind of model it
learns (``a3c.nn.models.MODELS``), which config groups it reads, the metrics it reports
(metrics.csv's and TensorBoard's ``losses/*`` columns are built from them), whether its
rollouts carry the observation after their last step, and whether its workers pipeline
(compute the next payload while the learner answers the previous one). The learner, the
worker, the model factory, the metrics, the config and the CLI look algorithms up here.

The two halves are named as ``"module:Class"``: data that ``learner/`` and ``workers/`` import
for themselves (``learner.main``, ``workers.worker``), so this layer never imports the layers
above it and ``--help`` stays free of torch. Its hyperparameters are data too:
``a3c/config/presets/<algo>.yaml``. A new algorithm is its learner file, its worker file (or a
reused agent), its math in ``a3c/losses.py``, its config group and one ``register`` call.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from a3c.config.schema import ALWAYS, GROUPS, TrainConfig
from a3c.errors import UserError
from a3c.wire.protocol import GRADIENTS, ROLLOUT, TRANSITIONS, Stats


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
class Metric:
    """One ``losses/*`` column an algorithm reports: the key in its stats and what it means."""

    name: str
    help: str

    @property
    def tag(self) -> str:
        return f"losses/{self.name}"


_POLICY = (Metric("policy_loss", "the policy-gradient term of the loss"),
           Metric("value_loss", "the value regression term"),
           Metric("entropy", "the policy's mean entropy"),
           Metric("grad_norm", "global norm of the gradient before clipping"),
           Metric("action_std", "Box actions: the Gaussian policy's mean standard deviation"))
_PPO = (Metric("approx_kl", "approximate KL between the behaviour and the updated policy"),
        Metric("clipfrac", "share of samples whose probability ratio was clipped"),
        Metric("kl_coef", "the adaptive KL penalty's coefficient (--kl-penalty)"))
_VTRACE = (Metric("rho_mean", "mean importance weight pi/mu of the rollouts' actions"),)
_EPSILON = (Metric("epsilon", "the workers' exploration epsilon"),)
_DQN = (Metric("td_loss", "Huber loss of the TD error"),
        Metric("q_mean", "mean action value of the sampled batch"),
        Metric("grad_norm", "global norm of the gradient before clipping"),
        Metric("replay_size", "transitions in the replay"), *_EPSILON)


@dataclass(frozen=True)
class Algorithm:
    """One algorithm on the transport."""

    name: str
    summary: str  # one line for --help and the README's table
    payload: str  # the message kind its workers send (GRADIENTS, ROLLOUT or TRANSITIONS)
    rule: str  # "module:Class" of its learner half, built as Class(model, cfg, env_info)
    agent: str  # "module:Class" of its worker half, built as Class(cfg, stepper, flat, slot, seed)
    model: str  # its kind of model, a key of a3c.nn.models.MODELS
    groups: tuple[str, ...]  # the config groups it reads besides ALWAYS
    metrics: tuple[Metric, ...] = ()  # its losses/* columns, in order
    # workers compute the next payload while the learner answers (one version of lag)
    pipelined: Callable[[TrainConfig], bool] = _always
    bootstrap_obs: bool = False  # rollouts also carry the observation after their last step
    # its steps wait at a barrier for every live worker (at most --sync-timeout)
    synchronous: Callable[[TrainConfig], bool] = _never
    # the most env steps one gradient payload may claim (rollouts and transitions show theirs
    # in their mask); see learner.trust
    max_gradient_steps: Callable[[TrainConfig, Stats], int] = _rollout_steps

    def reads(self, group: str | None) -> bool:
        """Whether this algorithm reads the settings of ``group`` (None: the top level)."""
        return group is None or group in ALWAYS or group in self.groups


ALGORITHMS: dict[str, Algorithm] = {}


def register(algo: Algorithm) -> Algorithm:
    """Add an algorithm (its name must be new, its groups known, its metrics named once)."""
    if algo.name in ALGORITHMS:
        raise ValueError(f"algorithm {algo.name!r} is registered twice")
    unknown = set(algo.groups) - {g.attr for g in GROUPS}
    if unknown:
        raise ValueError(f"algorithm {algo.name!r} reads unknown config groups {unknown}")
    names = [m.name for m in algo.metrics]
    if len(set(names)) != len(names):
        raise ValueError(f"algorithm {algo.name!r} names a metric twice: {names}")
    ALGORITHMS[algo.name] = algo
    return algo


def algorithm(name: str) -> Algorithm:
    """The record of ``name``; a UserError naming the known ones otherwise."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise UserError(f"--algo must be one of {', '.join(ALGORITHMS)}, got {name!r}") from None


_AC = ("model", "optim", "ac")
register(Algorithm(
    "a3c", "asynchronous advantage actor-critic: gradients applied on arrival", GRADIENTS,
    rule="learner.a3c:A3CRule", agent="workers.agents:GradientAgent",
    model="actor_critic", groups=_AC, metrics=_POLICY))
register(Algorithm(
    "a2c", "synchronous actor-critic: one gradient per live worker, averaged", GRADIENTS,
    rule="learner.a3c:A2CRule", agent="workers.agents:GradientAgent",
    model="actor_critic", groups=_AC, metrics=_POLICY, pipelined=_never,
    synchronous=_always))
register(Algorithm(
    "ppo", "proximal policy optimization: rollouts, epochs of clipped updates", ROLLOUT,
    rule="learner.ppo:PPORule", agent="workers.agents:RolloutAgent",
    model="actor_critic", groups=(*_AC, "ppo"), metrics=(*_POLICY, *_PPO),
    pipelined=_ppo_async,
    synchronous=_ppo_sync))
register(Algorithm(
    "impala", "IMPALA: rollouts from stale policies corrected by V-trace, asynchronous",
    ROLLOUT, rule="learner.impala:ImpalaRule", agent="workers.agents:RolloutAgent",
    model="actor_critic", groups=(*_AC, "vtrace"), metrics=(*_POLICY, *_VTRACE),
    bootstrap_obs=True))
register(Algorithm(
    "pg", "vanilla policy gradient (REINFORCE) over whole episodes", GRADIENTS,
    rule="learner.a3c:A3CRule", agent="workers.pg:EpisodeAgent",
    model="actor_critic", groups=(*_AC, "pg"), metrics=_POLICY,
    max_gradient_steps=_episode_steps))
register(Algorithm(
    "dqn", "deep Q-learning: transitions into the learner's replay, Double DQN", TRANSITIONS,
    rule="learner.dqn:DQNRule", agent="workers.agents:TransitionAgent",
    model="q_network", groups=("model", "optim", "dqn", "explore"), metrics=_DQN))
register(Algorithm(
    "qlearn", "tabular Q-learning on a discrete state space", TRANSITIONS,
    rule="learner.dqn:QLearnRule", agent="workers.agents:TransitionAgent",
    model="q_table", groups=("optim", "explore"), metrics=_EPSILON))


def load(path: str) -> Any:
    """The class a record names as ``"module:Class"``, imported now. Called by the layer that
    holds it (``learner.main`` for rules, ``workers.worker`` for agents), never from here."""
    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)


DATA_PARALLEL = ("ppo", "impala")  # --learners: the rules that learn from shared rollouts


def shardable(algo_name: str, cfg: TrainConfig, device: str) -> None:
    """A UserError unless this run's rule can be sharded (--learner-shards): gradients
    applied on arrival, on the CPU."""
    algo = algorithm(algo_name)
    if algo.payload != GRADIENTS or algo.synchronous(cfg):
        raise UserError(f"--learner-shards: {algo_name} is not sharded (a3c and pg are: their "
                        "gradients are applied on arrival; a2c's barrier and the rollout "
                        "algorithms need one learner, or data-parallel ones: --learners)")
    if device not in ("cpu", "auto"):
        raise UserError("--learner-shards: the shards apply gradients on the CPU; use --device "
                        "cpu")


def data_parallel(algo_name: str) -> None:
    """A UserError unless this algorithm has data-parallel learners (--learners)."""
    if algo_name not in DATA_PARALLEL:
        raise UserError(f"--learners: {algo_name} has no data-parallel learners (ppo and impala "
                        "do; a3c and pg shard theirs: --learner-shards)")


def check_learner_split(cfg: TrainConfig, learner_shards: int, learners: int,
                        device: str) -> None:
    """--learner-shards and --learners are possible for this run's algorithm."""
    if learner_shards > 1:
        shardable(cfg.algo, cfg, device)
    if learners > 1:
        data_parallel(cfg.algo)
