"""The schema of a run's configuration: dataclasses in groups, one line of help per field.

``TrainConfig`` holds what every algorithm reads at its top level (the env, the rollout shape,
the seed) and one nested group per concern: stop rules, run files and liveness, the model, the
optimizer, the actor-critic losses, PPO, DQN's replay, exploration, V-trace, the policy
gradient. On the command line, in YAML files and in presets every setting has one flat name
(``--lr``, ``t_max``), unique across the groups; ``a3c.config.settings`` maps flat names to groups,
coerces and validates them, and resolves defaults < preset < file < flags. Which groups an
algorithm reads is part of its record (``a3c.config.algorithms``); ``--help`` shows only those.

The help strings become the ``--help`` text (see ``a3c.app.cli``). Library code receives these
objects and never parses argv. This module imports neither torch nor zmq.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

OPTIMIZERS = ("rmsprop", "adam")
WIRE_DTYPES = ("float32", "float16", "bfloat16")
ENV_ERRORS = ("restart", "fail")
CNN_KINDS = ("auto", "a3c", "nature", "minatar")
PIXEL_NORMS = ("scale", "frame")
ACTIVATIONS = ("tanh", "relu")
DEFAULTS = ("measured", "a3c-paper")


def opt(default: Any, help: str, **meta: Any) -> Any:
    """A dataclass field with its help text (and optional ``choices``, ``minimum``, ...)."""
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: type(default)(default),
                     metadata={"help": help, **meta})
    return field(default=default, metadata={"help": help, **meta})


@dataclass
class StopConfig:
    """When the run ends, and how it is judged then."""

    total_steps: int = opt(5_000_000, "stop after this many env steps (of the whole run, a "
                           "resumed one's earlier sessions included)", minimum=1)
    time_limit: float = opt(0.0, "stop after this many seconds of training (0: no limit); like "
                            "--total-steps it counts the whole run, a resumed run's earlier "
                            "sessions included", minimum=0.0)
    target_return: Any = opt("auto", "stop when the mean training return reaches this: a number, "
                             "'auto' (the env's reward_threshold) or 'none'")
    target_window: int = opt(20, "episodes in the running mean compared to --target-return",
                             minimum=1)
    stop_on: str = opt("eval", "what stops a run at --target-return: 'eval' (the window "
                       "reaching it starts an evaluation of the current parameters, "
                       "--eval-episodes over the workers, and the run stops only if that "
                       "reaches it too; it is then the final evaluation) or 'window' (the "
                       "training window alone)", choices=("eval", "window"))
    eval_episodes: int = opt(20, "episodes of the final evaluation, spread over the workers (0 "
                             "skips it)", minimum=0)
    eval_every: int = opt(0, "also evaluate every this many env steps during training (eval/* "
                          "in TensorBoard and metrics.csv; the best parameters kept as "
                          "checkpoints/best.pt; 0: never)", minimum=0)
    eval_every_episodes: int = opt(5, "episodes of each evaluation during training", minimum=1)
    eval_greedy: bool = opt(False, "evaluate with the most likely action instead of sampling "
                            "(sampling is the policy the stop rule judged; dqn and qlearn "
                            "always evaluate greedily)")


@dataclass
class RunConfig:
    """The run's files, the wire and liveness."""

    wire_dtype: str = opt("float32", "gradients and parameters on the wire as float32, float16 "
                          "or bfloat16 (the model and optimizer stay float32)",
                          choices=WIRE_DTYPES)
    checkpoint_every: float = opt(60.0, "seconds between checkpoints", exclusive_minimum=0.0)
    checkpoint_every_updates: int = opt(0, "also checkpoint every this many updates (0: off)",
                                        minimum=0)
    keep_checkpoints: int = opt(3, "checkpoints kept on disk", minimum=1)
    checkpoint_retries: int = opt(5, "failed checkpoint writes in a row (a full disk, ...) "
                                  "after which the run stops; each is retried at the next "
                                  "interval, the last good checkpoint kept", minimum=1)
    log_every: float = opt(1.0, "seconds between metrics rows", exclusive_minimum=0.0)
    heartbeat_interval: float = opt(1.0, "seconds between worker heartbeats",
                                    exclusive_minimum=0.0)
    heartbeat_timeout: float = opt(10.0, "forget a worker silent for this many seconds",
                                   exclusive_minimum=0.0)
    env_errors: str = opt("restart", "an env that raises in reset() or step(), or returns a "
                          "NaN or Inf reward or observation: restart (make that env again, "
                          "drop its episode, count it) or fail (stop the run at the first, "
                          "exit 1)", choices=ENV_ERRORS)
    reject_patience: float = opt(60.0, "stop the run (exit 1) when every payload of a worker "
                                 "has been rejected for this many seconds (0: never)",
                                 minimum=0.0)
    env_step_timeout: float = opt(0.0, "an env step (or reset) longer than this many seconds "
                                  "is an env error (0: off; a slow step is shown as slow "
                                  "either way)", minimum=0.0)


@dataclass
class ModelConfig:
    """The network: encoder x optional LSTM core x heads."""

    hidden: list[int] = opt([64, 64], "hidden layer sizes of the MLP encoder, comma separated")
    cnn: str = opt("auto", "CNN for image observations: a3c (the A3C paper's), nature (the "
                   "Nature DQN's), minatar; auto picks minatar below 36x36, else a3c",
                   choices=CNN_KINDS)
    pixel_norm: str = opt("scale", "image inputs: scale (divide by the space's high) or frame "
                          "(then standardize each observation to zero mean and unit std, which "
                          "lifts small objects such as Pong's ball off the background)",
                          choices=PIXEL_NORMS)
    shared_encoder: bool = opt(True, "actor and critic share the encoder (off: the value has "
                               "its own, as in stable-baselines3's PPO)")
    lstm: bool = opt(False, "add an LSTM core between the encoder and the heads (the presets "
                     "turn it on for pixel envs)")
    lstm_size: int = opt(128, "LSTM hidden size", minimum=1)
    activation: str = opt("tanh", "activation of the MLP encoder's hidden layers",
                          choices=ACTIVATIONS)
    log_std_init: float = opt(0.0, "Box actions: initial log standard deviation of the "
                              "Gaussian policy")
    state_dependent_std: bool = opt(False, "Box actions: the Gaussian's log-std is an output of "
                                    "the network (default: one learned parameter per action "
                                    "dimension, as stable-baselines3)")
    squash: bool = opt(False, "Box actions: a tanh-squashed Gaussian rescaled to the bounds "
                       "(default: a Gaussian whose samples are clipped to the bounds when sent "
                       "to the env; the loss uses the unclipped sample)")
    norm_obs: bool = opt(False, "normalize vector observations by running mean and variance "
                         "over every worker's samples, kept in the model and checkpoints")
    norm_reward: bool = opt(False, "scale rewards by the running standard deviation of the "
                            "discounted return, over every worker's samples (as VecNormalize)")


@dataclass
class OptimConfig:
    """The learner's optimizer over the one flat parameter vector."""

    optimizer: str = opt("rmsprop", "optimizer on the learner (statistics shared by all "
                         "workers)", choices=OPTIMIZERS)
    lr: float = opt(7e-4, "learning rate (the step size alpha for qlearn)",
                    exclusive_minimum=0.0)
    lr_anneal: bool = opt(True, "anneal the learning rate linearly to 0 over --total-steps")
    rms_alpha: float = opt(0.99, "RMSProp smoothing constant", minimum=0.0, maximum=1.0)
    rms_eps: float = opt(0.1, "RMSProp epsilon (0.1 as in the A3C paper)", exclusive_minimum=0.0)
    rms_eps_inside: bool = opt(True, "RMSProp epsilon inside the square root, sqrt(g + eps) "
                               "(the A3C paper, TensorFlow); off: sqrt(g) + eps, as torch's "
                               "RMSprop")
    adam_eps: float = opt(1e-5, "Adam epsilon", exclusive_minimum=0.0)
    max_grad_norm: float = opt(40.0, "clip each gradient to this global norm (0 disables)",
                               minimum=0.0)


@dataclass
class ActorCriticConfig:
    """The policy-gradient losses and how asynchrony is bounded."""

    gae_lambda: float = opt(1.0, "GAE lambda (1.0 gives the A3C paper's n-step returns)",
                            minimum=0.0, maximum=1.0)
    value_coef: float = opt(0.5, "value loss coefficient", minimum=0.0)
    entropy_coef: float = opt(0.01, "entropy bonus coefficient", minimum=0.0)
    max_staleness: int = opt(16, "a3c, impala, pg: drop payloads computed more than this many "
                             "versions ago", minimum=0)
    apply_batch: str = opt("1", "a3c and pg: what the learner does with gradients that "
                           "queue up while it is busy: '1' applies each on its own, in arrival "
                           "order (the A3C paper); 'auto' applies those that arrived together "
                           "(up to 16) as one optimizer step, their transition-weighted mean as "
                           "a2c combines its workers' (1.06x-1.53x the gradients/s of '1' "
                           "with Pong-sized gradients, scripts/bench_scaling.py ceiling)",
                           choices=("1", "auto"))
    sync_timeout: float = opt(5.0, "a2c and synchronous ppo: seconds a step waits for the "
                              "slowest live worker before going on without it (shorter than "
                              "--heartbeat-timeout; a worker that dies is dropped at once)",
                              exclusive_minimum=0.0)


@dataclass
class PPOConfig:
    """Proximal policy optimization's epochs over each batch of rollouts."""

    epochs: int = opt(4, "epochs over each batch of rollouts", minimum=1)
    minibatches: int = opt(4, "minibatches per epoch", minimum=1)
    clip_coef: float = opt(0.2, "clipping range of the probability ratio", exclusive_minimum=0.0)
    clip_vloss: bool = opt(False, "clip the value loss around the behaviour values too")
    norm_adv: bool = opt(True, "normalize advantages within each minibatch")
    target_kl: float = opt(0.0, "stop a batch's epochs once the approximate KL exceeds this "
                           "(0: never)", minimum=0.0)
    kl_penalty: bool = opt(False, "the adaptive KL penalty objective instead of clipping")
    kl_coef: float = opt(1.0, "initial KL penalty coefficient (adapted toward --kl-target)",
                         minimum=0.0)
    kl_target: float = opt(0.01, "KL the adaptive penalty aims for", exclusive_minimum=0.0)
    asynchronous: bool = opt(False, "use each rollout as it arrives instead of waiting for "
                             "every worker's", flag="--async")
    max_policy_lag: int = opt(4, "with --async: drop rollouts more than this many versions old",
                              minimum=0)


@dataclass
class ReplayConfig:
    """DQN's replay, target network and Q head."""

    buffer_size: int = opt(100_000, "replay capacity in transitions", minimum=1)
    batch_size: int = opt(64, "transitions per learner step", minimum=1)
    learning_starts: int = opt(1000, "transitions in the replay before learning starts",
                               minimum=0)
    replay_ratio: float = opt(8.0, "transitions sampled for learning per env step",
                              exclusive_minimum=0.0)
    target_update: int = opt(1000, "learner steps between target network updates", minimum=1)
    tau: float = opt(1.0, "target update: 1 copies the network; below 1, Polyak averaging",
                     exclusive_minimum=0.0, maximum=1.0)
    n_step: int = opt(1, "n-step returns for the TD target", minimum=1)
    dueling: bool = opt(False, "dueling Q head (value + advantage streams)")
    prioritized: bool = opt(False, "prioritized replay (proportional)")
    per_alpha: float = opt(0.6, "prioritization exponent", minimum=0.0)
    per_beta: float = opt(0.4, "initial importance-sampling exponent (annealed to 1)",
                          minimum=0.0, maximum=1.0)
    checkpoint_replay: bool = opt(False, "include the replay buffer in checkpoints")


@dataclass
class ExplorationConfig:
    """Epsilon-greedy acting and how often workers get new parameters (dqn, qlearn)."""

    eps_start: float = opt(1.0, "initial exploration epsilon", minimum=0.0, maximum=1.0)
    eps_end: float = opt(0.05, "final exploration epsilon", minimum=0.0, maximum=1.0)
    eps_fraction: float = opt(0.1, "fraction of --total-steps over which epsilon decays",
                              exclusive_minimum=0.0, maximum=1.0)
    apex_eps: bool = opt(False, "a constant epsilon per worker, as Ape-X's 0.4^(1 + 7 i / (N - "
                         "1)) with N = 8: 0.4^(1 + i) for slot i mod 8, instead of the "
                         "decaying schedule")
    param_interval: int = opt(10, "learner steps (qlearn: updates) between parameter versions "
                              "sent to workers", minimum=1)


@dataclass
class VTraceConfig:
    """IMPALA's off-policy correction (Espeholt et al. 2018)."""

    rho_bar: float = opt(1.0, "V-trace: truncation of the importance weights in the temporal "
                         "differences and the policy gradient", exclusive_minimum=0.0)
    c_bar: float = opt(1.0, "V-trace: truncation of the trace coefficients",
                       exclusive_minimum=0.0)


@dataclass
class PGConfig:
    """The vanilla policy gradient (REINFORCE) over whole episodes."""

    baseline: bool = opt(False, "learn a state value and use G - V as the advantage (the "
                         "returns alone, normalized per batch, without it)")
    batch_episodes: int = opt(0, "whole episodes in each worker's gradient (0: one per env "
                              "of the worker)", minimum=0)


@dataclass(frozen=True)
class Group:
    """One nested group of TrainConfig: its attribute, its class and its --help title."""

    attr: str
    cls: type
    title: str


# The groups, in --help order. ``always`` groups apply to every algorithm.
GROUPS = (
    Group("stop", StopConfig, "stop rules and evaluation"),
    Group("run", RunConfig, "run files, wire and liveness"),
    Group("model", ModelConfig, "model"),
    Group("optim", OptimConfig, "optimizer"),
    Group("ac", ActorCriticConfig, "actor-critic"),
    Group("ppo", PPOConfig, "ppo"),
    Group("dqn", ReplayConfig, "dqn replay"),
    Group("explore", ExplorationConfig, "exploration"),
    Group("vtrace", VTraceConfig, "v-trace"),
    Group("pg", PGConfig, "policy gradient"),
)
ALWAYS = ("stop", "run")


@dataclass
class TrainConfig:
    """Everything that defines a run; the learner sends it to every worker in the welcome."""

    algo: str = opt("a3c", "training algorithm (one record each in a3c/config/algorithms.py)")
    defaults: str = opt("measured", "the defaults beneath the preset, file and flags: measured "
                        "(chosen per algorithm over scripts/bench_defaults.py's suite of "
                        "untuned tasks) or a3c-paper (the A3C paper's shared RMSProp, eps 0.1 "
                        "inside the square root, lr 7e-4 annealed, clipping at 40, and the "
                        "rest as before 2026-12-16)", choices=DEFAULTS)
    env: str = opt("CartPole-v1", "environment spec: a gymnasium id (CartPole-v1, ALE/Pong-v5, "
                   "MinAtar/Breakout-v1, VizdoomBasic-v1), mario:SuperMarioBros-1-1-v0, "
                   "retro:GAME, trading:spread or pkg.module:Factory")
    env_kwargs: dict[str, Any] = opt({}, "JSON object of keyword arguments passed to the env")
    envs_per_worker: int = opt(8, "envs each worker steps as one vector env", minimum=1)
    t_max: int = opt(16, "rollout length in steps per env before each payload", minimum=1)
    gamma: float = opt(0.99, "discount factor", minimum=0.0, maximum=1.0)
    seed: int = opt(1, "random seed (each worker and env derives its own from it)")
    stop: StopConfig = field(default_factory=StopConfig)
    run: RunConfig = field(default_factory=RunConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    ac: ActorCriticConfig = field(default_factory=ActorCriticConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    dqn: ReplayConfig = field(default_factory=ReplayConfig)
    explore: ExplorationConfig = field(default_factory=ExplorationConfig)
    vtrace: VTraceConfig = field(default_factory=VTraceConfig)
    pg: PGConfig = field(default_factory=PGConfig)


@dataclass
class LearnerOptions:
    """How the learner process is reached and where it writes (not sent to workers)."""

    bind: str = opt("tcp://127.0.0.1:5555", "address the learner's ROUTER socket binds")
    run_dir: str = opt("", "run folder (default: runs/<env>-<algo>-<time>)")
    resume: str = opt("", "continue the run in this run folder from its latest good checkpoint; "
                      "'auto' (with --run-dir DIR): resume DIR's run if it has one, else "
                      "start one there")
    keys: str = opt("", "CURVE keys folder (a3c keys generate): encrypt, and admit only its "
                    "allowlisted workers")
    insecure: bool = opt(False, "allow binding a non-loopback address without --keys")
    max_message_mb: float = opt(64.0, "largest message accepted, in MiB", exclusive_minimum=0.0)
    max_workers: int = opt(1024, "most workers known at once (more hellos are refused)",
                           minimum=1)
    expect_workers: int = opt(0, "a2c and synchronous ppo: hold the first step until this "
                              "many workers have joined (at most --sync-timeout after the "
                              "first payload), so a seeded run does not depend on which "
                              "worker started first; launch sets it to --workers", minimum=0)
    device: str = opt("cpu", "where the learner's model, optimizer and updates run: cpu, "
                      "cuda, cuda:N, or auto (cuda when there is one); workers act on the CPU "
                      "either way. A GPU pays for learner-side work (dqn, ppo, impala), not "
                      "for applying a3c/a2c gradients")
    wandb: str = opt("", "also send the metrics, config and summary to this Weights & Biases "
                     "project (pip install 'a3c-zmq[wandb]'; WANDB_MODE=offline keeps them in "
                     "the run folder)")
    learner_shards: int = opt(1, "a3c and pg: split the flat parameter vector over this many "
                              "learner processes, each applying its slice of every gradient "
                              "with its own socket and optimizer state (this learner is shard "
                              "0, the head; launch starts the others, by hand: a3c shard)",
                              minimum=1, maximum=64)
    learners: int = opt(1, "ppo and impala: this many data-parallel learner processes share "
                        "each update's rollouts and average their gradients "
                        "(torch.distributed: gloo on the CPU, nccl with --device cuda, a GPU "
                        "each); this learner is rank 0, the head; launch starts the others, "
                        "by hand: a3c rank", minimum=1, maximum=64)
    learners_bind: str = opt("tcp://127.0.0.1:29400", "--learners: where rank 0 hosts the "
                             "ranks' rendezvous (its traffic is not encrypted: loopback or a "
                             "trusted network; launch chooses a free loopback port)")


@dataclass
class WorkerOptions:
    """How a worker process finds its learner; the run's config comes in the welcome."""

    connect: str = opt("tcp://127.0.0.1:5555", "learner address to connect to")
    join: str = opt("", "a run folder on this host: wait until its learner listens, connect to "
                    "the address it bound and accept no other run (launch starts its workers "
                    "so; --connect is then not used)")
    workers: int = opt(1, "worker processes to start on this host", minimum=1)
    index: int = opt(0, "index of this worker on its host (names it in logs)", minimum=0)
    name: str = opt("", "this worker's identity on the wire (default: host-pid-index); launch "
                    "names its workers itself")
    request_timeout: float = opt(10.0, "seconds to wait for a reply before reconnecting",
                                 exclusive_minimum=0.0)
    max_backoff: float = opt(10.0, "longest wait between reconnect attempts, in seconds",
                             exclusive_minimum=0.0)
    give_up_after: float = opt(0.0, "exit after this many seconds without a learner (0: never)",
                               minimum=0.0)
    keys: str = opt("", "CURVE keys folder holding learner.key and workers/<key-name>.key_secret")
    key_name: str = opt("", "this worker's key pair in --keys (default: worker-<index>)")


@dataclass
class ShardOptions:
    """How a learner shard (1 .. K-1 of --learner-shards K) finds its head and serves."""

    connect: str = opt("tcp://127.0.0.1:5555", "the head learner's address")
    join: str = opt("", "a run folder on this host: wait until its learner listens and connect "
                    "to it (launch starts its shards so; --connect is then not used)")
    index: int = opt(1, "this shard's index, 1 .. K-1 (the head is 0)", minimum=1)
    bind: str = opt("tcp://127.0.0.1:*", "address this shard's ROUTER binds for the workers "
                    "(* as the port: one the system chooses)")
    advertise: str = opt("", "the host workers reach this shard at (default: the address its "
                         "head sees it connect from, for a wildcard --bind)")
    keys: str = opt("", "CURVE keys folder: the learner's key pair for the workers, "
                    "workers/<key-name> to reach the head")
    key_name: str = opt("", "this shard's key pair in --keys, to reach the head (default: "
                        "worker-<index>)")
    insecure: bool = opt(False, "allow binding a non-loopback address without --keys")
    max_message_mb: float = opt(64.0, "largest message accepted, in MiB", exclusive_minimum=0.0)


@dataclass
class RankOptions:
    """How a data-parallel learner rank (1 .. K-1 of --learners K) finds its head."""

    connect: str = opt("tcp://127.0.0.1:29400", "the head learner's --learners-bind")
    rank: int = opt(1, "this learner's rank, 1 .. K-1 (the head is 0)", minimum=1)


@dataclass
class LaunchOptions:
    """What only the launcher needs."""

    workers: int = opt(2, "worker processes to start", minimum=1)
    max_restarts: int = opt(10, "give up after this many worker restarts", minimum=0)
    plain: bool = opt(False, "print plain status lines instead of a live table")
    backend: str = opt("local", "where the processes run: local (this machine's processes) or "
                       "ray (the learner and each worker as Ray actors across a Ray cluster; "
                       "pip install 'a3c-zmq[ray]')", choices=("local", "ray"))
    ray_address: str = opt("", "--backend ray: the cluster to join (host:port of its head, "
                           "'auto', or ray://host:10001); empty starts Ray on this machine")
    ray_strategy: str = opt("SPREAD", "--backend ray: how the placement group lays the actors "
                            "out (SPREAD: across nodes where it can; PACK; STRICT_SPREAD)",
                            choices=("SPREAD", "PACK", "STRICT_SPREAD", "STRICT_PACK"))
