"""Typed configuration: one dataclass per role, one line of help per field.

The help strings become the ``--help`` text (see ``a3c.cli``). Library code receives these
objects and never parses argv. This module imports neither torch nor zmq so that the
launcher stays light.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from a3c.errors import UserError

ALGOS = ("a3c", "a2c", "ppo", "dqn", "qlearn")
OPTIMIZERS = ("rmsprop", "adam")


def opt(default: Any, help: str, **meta: Any) -> Any:
    """A dataclass field with its help text (and optional ``choices``, ``minimum``)."""
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: type(default)(default),
                     metadata={"help": help, **meta})
    return field(default=default, metadata={"help": help, **meta})


def ppo(default: Any, help: str, **meta: Any) -> Any:
    return opt(default, help, group="ppo", **meta)


def dqn(default: Any, help: str, **meta: Any) -> Any:
    return opt(default, help, group="dqn and qlearn", **meta)


@dataclass
class TrainConfig:
    """Everything that defines a run; the learner sends it to every worker in the welcome."""

    algo: str = opt("a3c", "training algorithm", choices=ALGOS)
    env: str = opt("CartPole-v1", "environment spec: a gymnasium id (CartPole-v1, ALE/Pong-v5, "
                   "MinAtar/Breakout-v1, VizdoomBasic-v1), mario:SuperMarioBros-1-1-v0, "
                   "retro:GAME, trading:spread or pkg.module:Factory")
    env_kwargs: dict = opt({}, "JSON object of keyword arguments passed to the env")
    envs_per_worker: int = opt(8, "envs each worker steps as one vector env", minimum=1)
    t_max: int = opt(16, "rollout length in steps per env before each payload", minimum=1)
    gamma: float = opt(0.99, "discount factor", minimum=0.0, maximum=1.0)
    gae_lambda: float = opt(1.0, "GAE lambda (1.0 gives the A3C paper's n-step returns)",
                            minimum=0.0, maximum=1.0)
    lr: float = opt(7e-4, "learning rate (the step size alpha for qlearn)",
                    exclusive_minimum=0.0)
    lr_anneal: bool = opt(True, "anneal the learning rate linearly to 0 over --total-steps")
    optimizer: str = opt("rmsprop", "optimizer on the learner (statistics shared by all workers)",
                         choices=OPTIMIZERS)
    rms_alpha: float = opt(0.99, "RMSProp smoothing constant", minimum=0.0, maximum=1.0)
    rms_eps: float = opt(0.1, "RMSProp epsilon (0.1 as in the A3C paper)", exclusive_minimum=0.0)
    rms_eps_inside: bool = opt(True, "RMSProp epsilon inside the square root, sqrt(g + eps) "
                               "(the A3C paper, TensorFlow); off: sqrt(g) + eps, as torch's "
                               "RMSprop")
    adam_eps: float = opt(1e-5, "Adam epsilon", exclusive_minimum=0.0)
    max_grad_norm: float = opt(40.0, "clip each gradient to this global norm (0 disables)",
                               minimum=0.0)
    value_coef: float = opt(0.5, "value loss coefficient", minimum=0.0)
    entropy_coef: float = opt(0.01, "entropy bonus coefficient", minimum=0.0)
    hidden: list = opt([64, 64], "hidden layer sizes of the MLP encoder, comma separated")
    cnn: str = opt("auto", "CNN for image observations: a3c (the A3C paper's), nature (the "
                   "Nature DQN's), minatar; auto picks minatar below 36x36, else a3c",
                   choices=("auto", "a3c", "nature", "minatar"))
    pixel_norm: str = opt("scale", "image inputs: scale (divide by the space's high) or frame "
                          "(then standardize each observation to zero mean and unit std, which "
                          "lifts small objects such as Pong's ball off the background)",
                          choices=("scale", "frame"))
    shared_encoder: bool = opt(True, "actor and critic share the encoder (off: the value has "
                               "its own, as in stable-baselines3's PPO)")
    lstm: bool = opt(False, "add an LSTM core between the encoder and the heads (the presets "
                     "turn it on for pixel envs)")
    lstm_size: int = opt(128, "LSTM hidden size", minimum=1)
    seed: int = opt(1, "random seed (each worker and env derives its own from it)")
    total_steps: int = opt(5_000_000, "stop after this many env steps", minimum=1)
    time_limit: float = opt(0.0, "stop after this many seconds of training (0: no limit)",
                            minimum=0.0)
    target_return: Any = opt("auto", "stop when the mean training return reaches this: a number, "
                             "'auto' (the env's reward_threshold) or 'none'")
    target_window: int = opt(20, "episodes in the running mean compared to --target-return",
                             minimum=1)
    eval_episodes: int = opt(20, "episodes of the final evaluation (0 skips it)", minimum=0)
    eval_greedy: bool = opt(False, "evaluate with the most likely action instead of sampling "
                            "(sampling is the policy the stop rule judged; dqn and qlearn "
                            "always evaluate greedily)")
    max_staleness: int = opt(16, "a3c: drop gradients computed more than this many versions ago",
                             minimum=0)
    sync_timeout: float = opt(10.0, "a2c and synchronous ppo: seconds a step waits for the "
                              "slowest live worker before going on without it",
                              exclusive_minimum=0.0)
    # ppo
    epochs: int = ppo(4, "epochs over each batch of rollouts", minimum=1)
    minibatches: int = ppo(4, "minibatches per epoch", minimum=1)
    clip_coef: float = ppo(0.2, "clipping range of the probability ratio", exclusive_minimum=0.0)
    clip_vloss: bool = ppo(False, "clip the value loss around the behaviour values too")
    norm_adv: bool = ppo(True, "normalize advantages within each minibatch")
    target_kl: float = ppo(0.0, "stop a batch's epochs once the approximate KL exceeds this "
                           "(0: never)", minimum=0.0)
    kl_penalty: bool = ppo(False, "the adaptive KL penalty objective instead of clipping")
    kl_coef: float = ppo(1.0, "initial KL penalty coefficient (adapted toward --kl-target)",
                         minimum=0.0)
    kl_target: float = ppo(0.01, "KL the adaptive penalty aims for", exclusive_minimum=0.0)
    asynchronous: bool = ppo(False, "use each rollout as it arrives instead of waiting for every "
                             "worker's", flag="--async")
    max_policy_lag: int = ppo(4, "with --async: drop rollouts more than this many versions old",
                              minimum=0)
    # dqn and qlearn
    buffer_size: int = dqn(100_000, "replay capacity in transitions", minimum=1)
    batch_size: int = dqn(64, "transitions per learner step", minimum=1)
    learning_starts: int = dqn(1000, "transitions in the replay before learning starts",
                               minimum=0)
    replay_ratio: float = dqn(8.0, "transitions sampled for learning per env step",
                              exclusive_minimum=0.0)
    target_update: int = dqn(1000, "learner steps between target network updates", minimum=1)
    tau: float = dqn(1.0, "target update: 1 copies the network; below 1, Polyak averaging",
                     exclusive_minimum=0.0, maximum=1.0)
    param_interval: int = dqn(10, "learner steps between parameter versions sent to workers",
                              minimum=1)
    eps_start: float = dqn(1.0, "initial exploration epsilon", minimum=0.0, maximum=1.0)
    eps_end: float = dqn(0.05, "final exploration epsilon", minimum=0.0, maximum=1.0)
    eps_fraction: float = dqn(0.1, "fraction of --total-steps over which epsilon decays",
                              exclusive_minimum=0.0, maximum=1.0)
    apex_eps: bool = dqn(False, "per-worker constant epsilons 0.4^(1 + 7 i / 7) over slots i mod "
                         "8, as in Ape-X, instead of the decaying schedule")
    n_step: int = dqn(1, "n-step returns for the TD target", minimum=1)
    dueling: bool = dqn(False, "dueling Q head (value + advantage streams)")
    prioritized: bool = dqn(False, "prioritized replay (proportional)")
    per_alpha: float = dqn(0.6, "prioritization exponent", minimum=0.0)
    per_beta: float = dqn(0.4, "initial importance-sampling exponent (annealed to 1)",
                          minimum=0.0, maximum=1.0)
    wire_dtype: str = opt("float32", "gradients and parameters on the wire as float32, float16 "
                          "or bfloat16 (the model and optimizer stay float32)",
                          choices=("float32", "float16", "bfloat16"))
    # run files and liveness
    checkpoint_every: float = opt(60.0, "seconds between checkpoints", exclusive_minimum=0.0)
    checkpoint_every_updates: int = opt(0, "also checkpoint every this many updates (0: off)",
                                        minimum=0)
    checkpoint_replay: bool = dqn(False, "include the replay buffer in checkpoints")
    keep_checkpoints: int = opt(3, "checkpoints kept on disk", minimum=1)
    log_every: float = opt(1.0, "seconds between metrics rows", exclusive_minimum=0.0)
    heartbeat_interval: float = opt(1.0, "seconds between worker heartbeats",
                                    exclusive_minimum=0.0)
    heartbeat_timeout: float = opt(10.0, "forget a worker silent for this many seconds",
                                   exclusive_minimum=0.0)

    def validate(self) -> None:
        """Raise UserError naming the first bad value."""
        check_fields(self)
        if not self.hidden or not all(isinstance(h, int) and h > 0 for h in self.hidden):
            raise UserError(f"--hidden must be positive integers, got {self.hidden!r}")
        if not isinstance(self.env_kwargs, dict):
            raise UserError("--env-kwargs must be a JSON object")
        target_value(self.target_return)
        if self.heartbeat_timeout <= self.heartbeat_interval:
            raise UserError("--heartbeat-timeout must be longer than --heartbeat-interval")


def target_value(raw: Any) -> float | None | str:
    """Parse --target-return: 'auto' (kept), 'none' (None) or a finite number."""
    if raw is None or (isinstance(raw, str) and raw.lower() == "none"):
        return None
    if isinstance(raw, str) and raw.lower() == "auto":
        return "auto"
    try:
        value = float(raw)
    except (TypeError, ValueError):
        raise UserError(f"--target-return must be a number, 'auto' or 'none', "
                        f"got {raw!r}") from None
    if not math.isfinite(value):
        raise UserError(f"--target-return must be finite, got {raw!r}")
    return value


# Fields whose flag is not their name ("async" is a Python keyword).
FLAG_NAMES = {f.name: f.metadata["flag"] for f in dataclasses.fields(TrainConfig)
              if "flag" in f.metadata}


@dataclass
class LearnerOptions:
    """How the learner process is reached and where it writes (not sent to workers)."""

    bind: str = opt("tcp://127.0.0.1:5555", "address the learner's ROUTER socket binds")
    run_dir: str = opt("", "run folder (default: runs/<env>-<algo>-<time>)")
    resume: str = opt("", "continue the run in this run folder from its latest good checkpoint")
    keys: str = opt("", "CURVE keys folder (a3c keys generate): encrypt, and admit only its "
                    "allowlisted workers")
    insecure: bool = opt(False, "allow binding a non-loopback address without --keys")
    max_message_mb: float = opt(64.0, "largest message accepted, in MiB", exclusive_minimum=0.0)
    max_workers: int = opt(1024, "most workers known at once (more hellos are refused)",
                           minimum=1)

    def validate(self) -> None:
        check_fields(self)
        check_address(self.bind, "--bind")
        if not is_loopback(self.bind) and not self.insecure and not self.keys:
            raise UserError(f"--bind {self.bind} would expose the learner beyond this host "
                            "without authentication: pass --keys DIR (a3c keys generate DIR), "
                            "or --insecure to accept that")


@dataclass
class WorkerOptions:
    """How a worker process finds its learner; the run's config comes in the welcome."""

    connect: str = opt("tcp://127.0.0.1:5555", "learner address to connect to")
    workers: int = opt(1, "worker processes to start on this host", minimum=1)
    index: int = opt(0, "index of this worker on its host (names it in logs)", minimum=0)
    request_timeout: float = opt(10.0, "seconds to wait for a reply before reconnecting",
                                 exclusive_minimum=0.0)
    max_backoff: float = opt(10.0, "longest wait between reconnect attempts, in seconds",
                             exclusive_minimum=0.0)
    give_up_after: float = opt(0.0, "exit after this many seconds without a learner (0: never)",
                               minimum=0.0)
    keys: str = opt("", "CURVE keys folder holding learner.key and workers/<key-name>.key_secret")
    key_name: str = opt("", "this worker's key pair in --keys (default: worker-<index>)")

    def validate(self) -> None:
        check_fields(self)
        check_address(self.connect, "--connect")


@dataclass
class LaunchOptions:
    """What only the launcher needs."""

    workers: int = opt(2, "worker processes to start", minimum=1)
    max_restarts: int = opt(10, "give up after this many worker restarts", minimum=0)
    plain: bool = opt(False, "print plain status lines instead of a live table")

    def validate(self) -> None:
        check_fields(self)


def flag(name: str) -> str:
    """The command-line spelling of a field name (see ``flag_of`` for renamed ones)."""
    return FLAG_NAMES.get(name, "--" + name.replace("_", "-"))


def to_argv(obj: Any) -> list[str]:
    """Flags that rebuild the dataclass ``obj`` exactly (the inverse of the CLI's parsing)."""
    argv = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, bool):
            argv.append(flag(f.name) if value else "--no-" + flag(f.name)[2:])
        elif isinstance(value, list):
            argv.append(f"{flag(f.name)}={','.join(str(v) for v in value)}")
        elif isinstance(value, dict):
            argv.append(f"{flag(f.name)}={json.dumps(value)}")
        elif value is None:
            argv.append(f"{flag(f.name)}=none")
        else:
            argv.append(f"{flag(f.name)}={value!r}" if isinstance(value, float)
                        else f"{flag(f.name)}={value}")
    return argv


def check_fields(obj: Any) -> None:
    """Check types, choices and bounds declared in each field's metadata."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        meta = f.metadata
        if "choices" in meta and value not in meta["choices"]:
            raise UserError(f"{flag(f.name)} must be one of {', '.join(meta['choices'])}, "
                            f"got {value!r}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if isinstance(value, float) and not math.isfinite(value):
            raise UserError(f"{flag(f.name)} must be finite, got {value!r}")
        if "minimum" in meta and value < meta["minimum"]:
            raise UserError(f"{flag(f.name)} must be >= {meta['minimum']}, got {value!r}")
        if "maximum" in meta and value > meta["maximum"]:
            raise UserError(f"{flag(f.name)} must be <= {meta['maximum']}, got {value!r}")
        if "exclusive_minimum" in meta and value <= meta["exclusive_minimum"]:
            raise UserError(f"{flag(f.name)} must be > {meta['exclusive_minimum']}, got {value!r}")


def check_address(address: str, what: str) -> None:
    """Accept tcp://host:port (port may be '*' when binding) and ipc:// addresses."""
    if address.startswith("ipc://") and len(address) > 6:
        return
    if not address.startswith("tcp://") or ":" not in address[6:]:
        raise UserError(f"{what} must look like tcp://HOST:PORT, got {address!r}")
    port = address.rsplit(":", 1)[1]
    if port != "*" and not (port.isdigit() and 0 < int(port) < 65536):
        raise UserError(f"{what} has a bad port {port!r} (1-65535)")


def is_loopback(address: str) -> bool:
    """True when a tcp:// address names the loopback interface (or for ipc://)."""
    if address.startswith("ipc://"):
        return True
    host = address[6:].rsplit(":", 1)[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


def field_default(f: dataclasses.Field) -> Any:
    """A field's default value (calling its factory if it has one)."""
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()  # type: ignore[misc,operator]


def coerce(cls: type, name: str, raw: Any) -> Any:
    """Convert a value from YAML or argv to the type of field ``name`` of ``cls``."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    default = field_default(f)
    what = flag(name)
    try:
        if isinstance(default, bool):
            if isinstance(raw, bool):
                return raw
            text = str(raw).strip().lower()
            if text in ("1", "true", "yes", "on"):
                return True
            if text in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if isinstance(default, int):
            if isinstance(raw, float) and raw.is_integer():
                return int(raw)
            if isinstance(raw, str):
                return int(float(raw)) if "e" in raw.lower() else int(raw.replace("_", ""))
            if isinstance(raw, int):
                return raw
            raise ValueError
        if isinstance(default, float):
            if isinstance(raw, (int, float, str)) and not isinstance(raw, bool):
                return float(raw)
            raise ValueError
        if isinstance(default, list):
            if isinstance(raw, str):
                return [int(x) for x in raw.split(",") if x.strip()]
            if isinstance(raw, (list, tuple)):
                return [int(x) for x in raw]
            raise ValueError
        if isinstance(default, dict):
            value = json.loads(raw) if isinstance(raw, str) else raw
            if not isinstance(value, dict):
                raise ValueError
            return value
        if name == "target_return":
            return target_value(raw)
        if isinstance(raw, (str, int, float)):
            return str(raw)
        raise ValueError
    except (ValueError, TypeError, json.JSONDecodeError):
        kind = type(default).__name__
        if isinstance(default, dict):
            kind = "JSON object"
        elif isinstance(default, list):
            kind = "comma-separated integers"
        raise UserError(f"{what} expects {kind}, got {raw!r}") from None


def build(cls: type, values: dict[str, Any]) -> Any:
    """Make a ``cls`` from a mapping of field names (or dashed flag names) to raw values."""
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, raw in values.items():
        name = key.replace("-", "_")
        if name not in names:
            raise UserError(f"unknown setting {key!r}")
        kwargs[name] = coerce(cls, name, raw)
    obj = cls(**kwargs)
    obj.validate()
    return obj


def load_yaml(path: str) -> dict[str, Any]:
    """Read a YAML mapping of setting names to values."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise UserError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as e:
        raise UserError(f"config file {path} is not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise UserError(f"config file {path} must hold a mapping of settings")
    return {str(k).replace("-", "_"): v for k, v in data.items()}


def train_config_from_dict(data: dict[str, Any]) -> TrainConfig:
    """Rebuild a TrainConfig sent in a welcome or stored in a checkpoint, ignoring unknown keys."""
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    return build(TrainConfig, {k: v for k, v in data.items() if k in names})
