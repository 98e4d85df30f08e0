"""Command line: ``a3c {learner,worker,shard,rank,config,eval,play,plot,envs,keys,launch}`` and
``launch``.

Flags are generated from the config dataclasses (their field help is the --help text), one
section per config group; ``--help`` shows the groups the chosen ``--algo`` reads and, next to
each default, the value the preset for ``--env`` would set. Precedence: defaults < preset <
YAML ``--config`` file < flags (``a3c.config.resolve``). Heavy modules (torch, the learner, the
worker) are imported only by the subcommand that needs them, and by name, so ``a3c`` (shared
code) does not depend on ``learner`` or ``workers`` at import time.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as installed
from typing import Any, NoReturn

from a3c.app.launcher import launch
from a3c.app.ray_backend import launch_ray
from a3c.config.algorithms import ALGORITHMS
from a3c.config.presets import defaults_for, preset_for
from a3c.config.resolve import Resolved, describe, file_settings, kind_layers, resolve
from a3c.config.schema import (
    DEFAULTS,
    GROUPS,
    LaunchOptions,
    LearnerOptions,
    RankOptions,
    ShardOptions,
    TrainConfig,
    WorkerOptions,
)
from a3c.config.settings import SB3_NAMES, Setting, flag, load_yaml, options, settings_of
from a3c.errors import UserError, closest
from a3c.wire.keys import generate
from envs import FAMILIES

RUN_CLASSES = (TrainConfig, LearnerOptions, LaunchOptions)


class Parser(argparse.ArgumentParser):
    """argparse with whole flag names only (``--worker 2`` is not ``--workers 2``) and a usage
    error in one line that points to --help, not the 40-line usage."""

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        if message.startswith("unrecognized arguments:"):
            message += self.suggestion(message.split(":", 1)[1].split())
        self.exit(2, f"error: {message}; see {self.prog} --help\n")

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        self.seen = list(sys.argv[1:] if args is None else args)  # for error()'s suggestion
        return super().parse_known_args(args, namespace)

    def suggestion(self, words: list[str]) -> str:
        """' (did you mean --epochs?)' for the first unknown flag near a flag of the command
        given (every flag: the groups --help hides are flags too); stable-baselines3's names
        (``--learning-rate``) point to ours."""
        parser: argparse.ArgumentParser = self
        for action in self._actions:  # the subcommand given, if any
            if isinstance(action, argparse._SubParsersAction):
                given = [w for w in getattr(self, "seen", []) if w in action.choices]
                parser = action.choices[given[0]] if given else self
        flags: set[str] = {s for a in parser._actions for s in a.option_strings
                           if s.startswith("--")}
        for word in (w.split("=", 1)[0] for w in words if w.startswith("--")):
            sb3 = SB3_NAMES.get(word[2:].replace("-", "_"))
            if sb3 is not None and flag(sb3) in flags:
                return f" (did you mean {flag(sb3)}, stable-baselines3's {word[2:]}?)"
            close = closest(word, flags)
            if close:
                return f" (did you mean {close}?)"
        return ""


def version() -> str:

    try:
        return installed("a3c-zmq")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _shown(value: Any) -> str:
    if isinstance(value, list):
        return ",".join(map(str, value))
    if isinstance(value, dict):
        return json.dumps(value)
    return str(value)


def add_settings(parser: argparse.ArgumentParser, title: str, settings: Sequence[Setting], *,
                 hidden: bool = False, preset: dict[str, Any] | None = None,
                 preset_label: str = "", base: dict[str, Any] | None = None) -> None:
    """One flag per setting, in a section ``title`` (parsed but not listed when ``hidden``);
    --help shows the default (``base``'s value where the algorithm's defaults set one) and,
    where ``preset`` sets a value, that beside it."""
    group = parser.add_argument_group(title)
    for s in settings:
        default = s.default
        shown = (base or {}).get(s.name, default)
        parts = [] if "(default" in s.help else [f"default: {_shown(shown) or 'none'}"]
        if preset and s.name in preset:
            parts.append(f"{preset_label}: {_shown(preset[s.name])}")
        text = s.help + (f" ({'; '.join(parts)})" if parts else "")
        if hidden:
            text = argparse.SUPPRESS
        if isinstance(default, bool):
            group.add_argument(s.flag, dest=s.name, action=argparse.BooleanOptionalAction,
                               default=argparse.SUPPRESS, help=text)
            continue
        choices = tuple(ALGORITHMS) if s.name == "algo" else s.field.metadata.get("choices")
        group.add_argument(s.flag, dest=s.name, default=argparse.SUPPRESS, choices=choices,
                           metavar=s.name.upper() if not choices else None, help=text)


def scan(argv: Sequence[str]) -> tuple[str, str, bool, str]:
    """The --algo, --env, --preset and --defaults that ``argv`` (or its --config file) asks
    for."""
    p = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    p.add_argument("--algo", default=None)
    p.add_argument("--env", default=None)
    p.add_argument("--defaults", default=None)
    p.add_argument("--config", default=None)
    p.add_argument("--preset", action=argparse.BooleanOptionalAction, default=True)
    ns, _ = p.parse_known_args(list(argv))
    algo, env, defaults = ns.algo, ns.env, ns.defaults
    if ns.config and ns.config != "-" and (algo is None or env is None or defaults is None):
        try:
            values = load_yaml(ns.config)
        except UserError:
            values = {}
        algo = algo or values.get("algo")
        env = env or values.get("env")
        defaults = defaults or values.get("defaults")
    return (str(algo or TrainConfig.algo), str(env or TrainConfig.env), bool(ns.preset),
            str(defaults or TrainConfig.defaults))


def add_train_settings(parser: argparse.ArgumentParser, argv: Sequence[str]) -> None:
    """TrainConfig's flags: its top level as 'training', then one section per group. The
    groups the scanned --algo does not read are parsed (a3c.config.resolve refuses them with a
    reason) but not listed."""
    algo, env, use_preset, which = scan(argv)
    record = ALGORITHMS.get(algo, ALGORITHMS[TrainConfig.algo])
    preset, label = preset_for(env, record.name) if use_preset else ({}, "")
    named = which if which in DEFAULTS else TrainConfig.defaults
    base = defaults_for(record.name, named)[0]
    # the kinds of model and actions as the flags and the preset make them (a file's
    # settings are not read)
    seen = {"env": env, **base, **preset, **({"lstm": True} if "--lstm" in argv else {})}
    for values, _ in kind_layers(record.name, named, seen):
        base = {**base, **values}
    table = settings_of(TrainConfig).values()
    add_settings(parser, "training", [s for s in table if s.group is None], preset=preset,
                 preset_label=label, base=base)
    for g in GROUPS:
        add_settings(parser, g.title, [s for s in table if s.group == g.attr],
                     hidden=not record.reads(g.attr), preset=preset, preset_label=label,
                     base=base)
    others = ", ".join(a for a in ALGORITHMS if a != record.name)
    parser.epilog = (f"Listed: the settings --algo {record.name} reads. For those of the other "
                     f"algorithms ({others}) add --algo NAME before --help. `a3c config --env "
                     f"ENV --algo ALGO [flags]` prints every value a run would use and where "
                     f"it comes from.")


def _run_flags(parser: argparse.ArgumentParser, argv: Sequence[str], launch: bool) -> None:
    """The flags of the commands that resolve a run."""
    parser.add_argument("--config", metavar="FILE",
                        help="YAML file of settings (flag names with - or _, flat or in their "
                             "groups as config.yaml keeps them; - reads standard input); "
                             "flags override it")
    parser.add_argument("--preset", action=argparse.BooleanOptionalAction, default=True,
                        help="apply the tuned settings kept for --env, if any, beneath the "
                             "config file and flags (default: on; see a3c/config/presets.py)")
    if launch:
        add_settings(parser, "launch", list(settings_of(LaunchOptions).values()))
    add_train_settings(parser, argv)
    add_settings(parser, "learner", list(settings_of(LearnerOptions).values()))


def resolved(ns: argparse.Namespace) -> Resolved:
    """The run the parsed flags describe: defaults < preset < --config file < flags."""
    known = {n for cls in RUN_CLASSES for n in settings_of(cls)}
    flags = {k: v for k, v in vars(ns).items() if k in known}
    path = getattr(ns, "config", None)
    file = file_settings(load_yaml(path), path) if path else {}
    return resolve(flags, file=file, file_label=str(path or ""),
                   preset=bool(getattr(ns, "preset", True)))


def _learner_parser(sub: Any, argv: Sequence[str]) -> None:
    p = sub.add_parser("learner", help="run the learner (parameter server) of a run",
                       description="Run the learner: binds a ROUTER, holds the global model, "
                                   "decides when the run stops and writes the run folder.")
    _run_flags(p, argv, launch=False)
    p.set_defaults(func=cmd_learner)


def _config_parser(sub: Any, argv: Sequence[str]) -> None:
    p = sub.add_parser("config", help="print a run's resolved config and each value's source",
                       description="Resolve defaults < preset < --config < flags as launch "
                                   "does, print every value the algorithm reads and where it "
                                   "came from, and start nothing.")
    p.add_argument("--yaml", action="store_true",
                   help="print the resolved config as YAML, a file --config accepts")
    _run_flags(p, argv, launch=True)
    p.set_defaults(func=cmd_config)


def _process_parser(sub: Any, name: str, cls: type, func: Any, help: str,
                    description: str) -> None:
    """A command that runs one kind of process, its flags those of ``cls``."""
    p = sub.add_parser(name, help=help, description=description)
    add_settings(p, name, list(settings_of(cls).values()))
    p.set_defaults(func=func)


def _process_parsers(sub: Any) -> None:
    _process_parser(sub, "worker", WorkerOptions, cmd_worker,
                    "run worker process(es) that connect to a learner",
                    "Run workers: each connects to the learner, receives the run's config and "
                    "parameters, and sends its payloads.")
    _process_parser(sub, "shard", ShardOptions, cmd_shard,
                    "run a learner shard (1 .. K-1 of --learner-shards K) that joins its head "
                    "learner",
                    "A learner shard: joins the head learner (a3c learner --learner-shards K) "
                    "and applies its slice of every gradient. launch starts these itself.")
    _process_parser(sub, "rank", RankOptions, cmd_rank,
                    "run a data-parallel learner rank (1 .. K-1 of --learners K) that joins "
                    "its head learner",
                    "A data-parallel learner rank: joins the head learner's rendezvous (a3c "
                    "learner --learners K) and learns on its share of every update. launch "
                    "starts these itself.")


def _checkpoint_flags(p: argparse.ArgumentParser, episodes: int, seed: int) -> None:
    """The flags of the commands that play a checkpoint's policy (eval, play)."""
    p.add_argument("--checkpoint", required=True, metavar="PATH",
                   help="a checkpoint file, a checkpoints folder or a run folder")
    p.add_argument("--env", default=None, help="env spec (default: the run's)")
    p.add_argument("--episodes", type=int, default=episodes,
                   help=f"episodes to play (default: {episodes})")
    p.add_argument("--seed", type=int, default=seed, help="seed of the (first) episode")
    p.add_argument("--greedy", action="store_true",
                   help="take the most likely action instead of sampling from the policy")


def _eval_parser(sub: Any) -> None:
    p = sub.add_parser("eval", help="evaluate a checkpoint",
                       description="Load a checkpoint (weights only) and report the mean and "
                                   "standard deviation of the return.")
    _checkpoint_flags(p, episodes=20, seed=12345)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--show-table", action="store_true",
                   help="qlearn: print the Q table and the greedy policy on the map")
    p.set_defaults(func=cmd_eval)


def _play_parser(sub: Any) -> None:
    p = sub.add_parser("play", help="watch or record a trained agent",
                       description="Play episodes with a checkpoint's policy (any algorithm), "
                                   "print each episode's return, and record them as an MP4.")
    _checkpoint_flags(p, episodes=1, seed=0)
    p.add_argument("--video", metavar="OUT.mp4",
                   help="record the episodes' frames: an H.264 MP4, or a GIF for a .gif path")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second of the video")
    p.add_argument("--render", choices=["human"], default=None,
                   help="show the env in a window (needs a display)")
    p.add_argument("--picture", metavar="OUT.png",
                   help="envs that draw their episodes (spread trading: price, position and "
                        "P&L of the last episode)")
    p.set_defaults(func=cmd_play)


def _export_parser(sub: Any) -> None:
    p = sub.add_parser("export", help="write a trained policy as ONNX or TorchScript",
                       description="Write one batched step of a checkpoint's policy as an "
                                   "ONNX model (onnxruntime, TensorRT, a browser) and/or a "
                                   "TorchScript module (libtorch): the observation (or one "
                                   "input per key of a Dict observation, the action mask "
                                   "included) and the LSTM state in; logits, or mean and "
                                   "log_std, or q_values, the value and the next state out.")
    p.add_argument("--checkpoint", required=True, metavar="PATH",
                   help="a checkpoint file, a checkpoints folder or a run folder")
    p.add_argument("--onnx", metavar="FILE.onnx", help="write an ONNX model here")
    p.add_argument("--torchscript", metavar="FILE.pt", help="write a TorchScript module here")
    p.add_argument("--env", default=None, help="env spec (default: the run's)")
    p.set_defaults(func=cmd_export)


def _tune_parser(sub: Any) -> None:
    p = sub.add_parser("tune", help="search hyperparameters with Optuna, each trial real runs",
                       description="Search an algorithm's hyperparameters on an env with "
                                   "Optuna (TPE, a median or hyperband pruner on periodic "
                                   "evaluations). Each trial is --seeds runs of launch; the "
                                   "study lives in --storage, which several a3c tune "
                                   "processes can share; the same command resumes a killed "
                                   "study. The best trial's settings are written as a config "
                                   "file for launch --config.")
    p.add_argument("--env", default="CartPole-v1", help="env spec (default: CartPole-v1)")
    p.add_argument("--algo", default="a3c", help="algorithm (default: a3c)")
    p.add_argument("--trials", type=int, default=20,
                   help="finished (complete or pruned) trials the study ends with (default: 20)")
    p.add_argument("--seeds", type=int, default=1, help="runs per trial, seeds 1..S (default: 1)")
    p.add_argument("--total-steps", type=int, default=100_000,
                   help="env steps of each run (default: 100000)")
    p.add_argument("--eval-every", type=int, default=0,
                   help="env steps between a run's evaluations, reported to the pruner "
                        "(default: a tenth of --total-steps)")
    p.add_argument("--eval-episodes", type=int, default=10,
                   help="episodes of each evaluation (default: 10)")
    p.add_argument("--workers", type=int, default=2, help="workers of each run (default: 2)")
    p.add_argument("--parallel", type=int, default=1,
                   help="trials at once in this process (default: 1)")
    p.add_argument("--storage", default="",
                   help="an Optuna storage URL (default: sqlite:///STUDY_DIR/study.db)")
    p.add_argument("--study-name", default="", help="the study's name (default: ALGO-ENV)")
    p.add_argument("--study-dir", default="",
                   help="where the trials' run folders go (default: tune/STUDY_NAME)")
    p.add_argument("--output", default="",
                   help="the best trial's config file (default: STUDY_DIR/best.yaml)")
    p.add_argument("--space", default="", metavar="FILE.yaml",
                   help="a search space file replacing the algorithm's")
    p.add_argument("--show-space", action="store_true",
                   help="print the algorithm's search space and exit")
    p.add_argument("--pruner", choices=["median", "hyperband"], default="median",
                   help="how trials are pruned (default: median)")
    p.add_argument("--prune-warmup", type=int, default=-1,
                   help="evaluations a trial makes before the median pruner may stop it "
                        "(default: a third of a run's evaluations)")
    p.add_argument("--sampler-seed", type=int, default=None,
                   help="seed of the TPE sampler (default: none)")
    p.add_argument("--config", default="",
                   help="a config file every run takes beneath the trial's settings")
    p.add_argument("--backend", choices=["local", "ray", "slurm"], default="local",
                   help="where each run's processes go: this host; a Ray cluster (launch "
                        "--backend ray); or a Slurm job per run (sbatch scripts/slurm.sbatch: "
                        "the learner on the job's first node, --workers workers on each other "
                        "node; the study folder on a file system the nodes share)")
    p.add_argument("--ray-address", default="",
                   help="--backend ray: the cluster's head, host:port (default: a Ray started "
                        "on this machine for each run)")
    p.add_argument("--sbatch-script", default="", metavar="FILE",
                   help="--backend slurm: the batch script (default: scripts/slurm.sbatch)")
    p.add_argument("--sbatch-args", default="", metavar="'OPTIONS'",
                   help="--backend slurm: more sbatch options for every job, e.g. "
                        "'--partition=cpu --time=1:00:00 --nodes=3' (default: --nodes=2)")
    p.add_argument("--plain", action="store_true",
                   help="print a line per trial event, not the live table")
    p.set_defaults(func=cmd_tune)


def _plot_parser(sub: Any) -> None:
    p = sub.add_parser("plot", help="plot learning curves of run folders",
                       description="Learning curves from episodes.csv: each training "
                                   "episode's return, smoothed over episodes, with a band, one "
                                   "line per run; the target and the point where the run was "
                                   "solved are marked.")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders")
    p.add_argument("-o", "--output", default="curves.png",
                   help="PNG to write (default: curves.png)")
    p.add_argument("--x", choices=["env_steps", "wall_s"], default="env_steps",
                   help="x axis (default: env_steps)")
    p.add_argument("--window", type=int, default=None,
                   help="episodes in the moving mean (default: each run's --target-window, "
                        "the stop rule's)")
    p.add_argument("--title", default=None, help="figure title")
    p.set_defaults(func=cmd_plot)


def _envs_parser(sub: Any) -> None:
    p = sub.add_parser("envs", help="list the env families, which are installed, examples",
                       description="The env families --env understands.")
    p.set_defaults(func=cmd_envs)


def _keys_parser(sub: Any) -> None:
    p = sub.add_parser("keys", help="make CURVE keys for an authenticated, encrypted run",
                       description="Manage CURVE keys (see a3c/wire/keys.py for the layout).")
    keys_sub = p.add_subparsers(dest="keys_command", required=True)
    gen = keys_sub.add_parser("generate", help="make the learner's pair and worker pairs",
                              description="Make DIR/learner.key[_secret], "
                                          "DIR/workers/worker-<i>.key[_secret] and the "
                                          "learner's allowlist DIR/allowed/. Existing keys are "
                                          "kept.")
    gen.add_argument("dir", metavar="DIR", help="keys folder")
    gen.add_argument("--workers", type=int, default=8, help="worker key pairs (default: 8)")
    gen.set_defaults(func=cmd_keys)


LAUNCH_DESCRIPTION = ("Start one learner and --workers worker processes on this machine, "
                      "show a live status table, and stop when the run reaches "
                      "--target-return, --total-steps or --time-limit; then evaluate.")


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The ``a3c`` parser; ``argv`` decides which setting groups --help lists."""
    parser = Parser(prog="a3c", description="Distributed asynchronous actor-learner training "
                                            "over ZeroMQ.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    _learner_parser(sub, argv)
    _process_parsers(sub)  # worker, shard, rank
    _config_parser(sub, argv)
    _eval_parser(sub)
    _play_parser(sub)
    _export_parser(sub)
    _tune_parser(sub)
    _plot_parser(sub)
    _envs_parser(sub)
    _keys_parser(sub)
    launch = sub.add_parser("launch", help="start a learner and N workers and watch them",
                            description=LAUNCH_DESCRIPTION)
    _run_flags(launch, argv, launch=True)
    launch.set_defaults(func=cmd_launch)
    return parser


def launch_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The ``launch`` parser (the same flags as ``a3c launch``)."""
    parser = Parser(prog="launch", description=LAUNCH_DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    _run_flags(parser, argv, launch=True)
    parser.set_defaults(func=cmd_launch)
    return parser


def cmd_learner(ns: argparse.Namespace) -> int:
    r = resolved(ns)
    return int(importlib.import_module("learner.main").run_learner(r.cfg, r.learner))


def cmd_worker(ns: argparse.Namespace) -> int:
    opts = options(WorkerOptions, {k: v for k, v in vars(ns).items()
                                   if k in settings_of(WorkerOptions)})
    return int(importlib.import_module("workers.worker").run_worker(opts))


def cmd_shard(ns: argparse.Namespace) -> int:
    opts = options(ShardOptions, {k: v for k, v in vars(ns).items()
                                  if k in settings_of(ShardOptions)})
    return int(importlib.import_module("learner.shards").run_shard(opts))


def cmd_rank(ns: argparse.Namespace) -> int:
    opts = options(RankOptions, {k: v for k, v in vars(ns).items()
                                 if k in settings_of(RankOptions)})
    return int(importlib.import_module("learner.dataparallel").run_rank(opts))


def cmd_config(ns: argparse.Namespace) -> int:
    r = resolved(ns)
    print(r.yaml() if ns.yaml else describe(r), end="\n" if not ns.yaml else "")
    return 0


def cmd_launch(ns: argparse.Namespace) -> int:
    r = resolved(ns)
    if r.launch.backend == "ray":

        return launch_ray(r)

    return launch(r)


def cmd_eval(ns: argparse.Namespace) -> int:
    # start-up cost: torch (the CLI's other commands and --help stay free of it)
    from a3c.acting.episodes import evaluate_checkpoint
    from a3c.nn.models import configure_torch

    configure_torch()
    if ns.episodes < 1:
        raise UserError("--episodes must be >= 1")
    result = evaluate_checkpoint(ns.checkpoint, ns.episodes, seed=ns.seed, env=ns.env,
                                 greedy=ns.greedy, show_table=ns.show_table)
    table = result.pop("table")
    if ns.json:
        print(json.dumps(result if table is None else {**result, "table": table}))
    else:
        if table is not None:
            print(table)
        rate = result["success_rate"]
        print(f"{result['env']}: {result['mean']:.2f} +/- {result['std']:.2f} over "
              f"{result['episodes']} episodes"
              + ("" if rate is None else f", success in {rate:.0%}")
              + f" (checkpoint {result['checkpoint']})")
    return 0


def cmd_play(ns: argparse.Namespace) -> int:
    # start-up cost: torch (the CLI's other commands and --help stay free of it)
    from a3c.app.play import play
    from a3c.nn.models import configure_torch

    configure_torch()

    episodes = play(ns.checkpoint, env=ns.env, episodes=ns.episodes, video=ns.video,
                    greedy=ns.greedy, render=ns.render, seed=ns.seed, fps=ns.fps,
                    picture=ns.picture)
    for i, ep in enumerate(episodes):
        print(f"episode {i + 1}: return {ep.ret:.2f} in {ep.length} steps")
    if episodes[-1].lake:
        print("path of the last episode (* where the agent stood):\n" + episodes[-1].lake)
    if ns.video:
        print(f"video: {ns.video}")
    if ns.picture:
        print(f"picture: {ns.picture}")
    return 0


def cmd_export(ns: argparse.Namespace) -> int:
    from a3c.app.export import export  # start-up cost: torch
    from a3c.nn.models import configure_torch

    configure_torch()
    step = export(ns.checkpoint, onnx=ns.onnx, torchscript=ns.torchscript, env=ns.env)
    shown = ", ".join(step.input_names()) + " -> " + ", ".join(step.output_names())
    for path in (ns.onnx, ns.torchscript):
        if path:
            print(f"wrote {path} ({shown})")
    return 0


def cmd_tune(ns: argparse.Namespace) -> int:
    from a3c.app.tune import TuneOptions, show_space, tune  # start-up cost: optuna

    if ns.show_space:
        print(show_space(ns.algo, ns.space or None))
        return 0
    fields = {k: v for k, v in vars(ns).items()
              if k in TuneOptions.__dataclass_fields__ and k != "log"}
    return tune(TuneOptions(**fields))


def cmd_plot(ns: argparse.Namespace) -> int:
    from a3c.app.plot import plot_runs  # start-up cost: matplotlib

    curves = plot_runs(ns.runs, ns.output, x=ns.x, window=ns.window, title=ns.title)
    print(f"{ns.output}: {len(curves)} runs ({', '.join(c.label for c in curves)})")
    return 0


def cmd_envs(ns: argparse.Namespace) -> int:

    for f in FAMILIES.values():
        state = "installed" if f.installed() else f"pip install 'a3c-zmq[{f.extra}]'"
        print(f"{f.name:<8} {f.what}\n         {state}; e.g. --env {', --env '.join(f.examples)}")
    return 0


def cmd_keys(ns: argparse.Namespace) -> int:

    if ns.workers < 1:
        raise UserError("--workers must be >= 1")
    made = generate(ns.dir, ns.workers, log=lambda text: print(text, file=sys.stderr))
    print(f"{len(made)} key pairs made in {ns.dir}: give workers {ns.dir}/learner.key and "
          f"their own workers/worker-<i>.key_secret; the learner uses {ns.dir}/learner.key_secret"
          f" and admits the public keys in {ns.dir}/allowed/")
    return 0


def run(argv: Sequence[str] | None, make: Any) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    ns = make(args).parse_args(args)
    try:
        return int(ns.func(ns))
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `a3c config | head`: the reader left; nothing to say

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def main(argv: Sequence[str] | None = None) -> int:
    """The ``a3c`` command."""
    return run(argv, build_parser)


def launch_main(argv: Sequence[str] | None = None) -> int:
    """The ``launch`` command (the same as ``a3c launch``)."""
    return run(argv, launch_parser)


if __name__ == "__main__":
    sys.exit(main())
