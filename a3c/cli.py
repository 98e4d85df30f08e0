"""Command line: ``a3c {learner,worker,eval,launch}`` and ``launch``.

Flags are generated from the config dataclasses (their field help is the --help text).
Precedence: defaults < YAML ``--config`` file < flags. Heavy modules (torch, the learner, the
worker) are imported only by the subcommand that needs them, and by name, so ``a3c`` (shared
code) does not depend on ``learner`` or ``workers`` at import time.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from a3c.config import (
    LaunchOptions,
    LearnerOptions,
    TrainConfig,
    WorkerOptions,
    build,
    field_default,
    flag,
    load_yaml,
)
from a3c.errors import UserError
from a3c.presets import preset_for


def add_fields(parser: argparse.ArgumentParser, cls: type, title: str,
               skip: Sequence[str] = ()) -> None:
    """One flag per dataclass field, its help from the field's metadata (fields with a
    ``group`` get their own section)."""
    groups: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        section = f.metadata.get("group")
        name = f"{title} ({section})" if section else title
        if name not in groups:
            groups[name] = parser.add_argument_group(name)
        group = groups[name]
        default = field_default(f)
        help_text = f.metadata.get("help", "")
        if isinstance(default, bool):
            group.add_argument(flag(f.name), dest=f.name, action=argparse.BooleanOptionalAction,
                               default=argparse.SUPPRESS,
                               help=f"{help_text} (default: {default})")
            continue
        shown = ",".join(map(str, default)) if isinstance(default, list) else default
        if isinstance(default, dict):
            shown = json.dumps(default)
        choices = f.metadata.get("choices")
        group.add_argument(flag(f.name), dest=f.name, default=argparse.SUPPRESS, choices=choices,
                           metavar=f.name.upper() if not choices else None,
                           help=f"{help_text} (default: {shown})")


def gather(ns: argparse.Namespace, cls: type, file_values: dict[str, Any],
           base: dict[str, Any] | None = None) -> Any:
    """A validated ``cls`` from ``base`` (a preset or a resumed run's config), the YAML
    values and the flags given, later ones winning."""
    names = {f.name for f in dataclasses.fields(cls)}
    given = {**file_values, **vars(ns)}
    values = {k: v for k, v in (base or {}).items() if k in names}
    values.update({k: v for k, v in given.items() if k in names})
    return build(cls, values)


def base_values(ns: argparse.Namespace, file_values: dict[str, Any]) -> dict[str, Any]:
    """What the given settings sit on: a resumed run's own config.yaml, else the env's preset.

    Resuming, the run folder is the one resumed, whatever its config.yaml says."""
    given = {**file_values, **vars(ns)}
    if given.get("resume"):
        folder = str(given["resume"])
        saved = read_run_config(folder)
        return {**saved, "run_dir": folder, "resume": folder}
    if getattr(ns, "preset", True):
        return preset_for(str(given.get("env", TrainConfig.env)),
                          str(given.get("algo", TrainConfig.algo)))
    return {}


def read_run_config(folder: str) -> dict[str, Any]:
    """A run folder's config.yaml as a dict."""
    import yaml

    path = Path(folder) / "config.yaml"
    if not path.is_file():
        raise UserError(f"--resume {folder}: not a run folder (no config.yaml)")
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise UserError(f"{path} is not a mapping of settings")
    return data


def file_values(ns: argparse.Namespace, *classes: type) -> dict[str, Any]:
    """Settings from --config, checked against the fields of ``classes``."""
    path = getattr(ns, "config", None)
    if not path:
        return {}
    values = load_yaml(path)
    known = {f.name for cls in classes for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise UserError(f"config file {path} has unknown settings: {', '.join(unknown)}")
    return values


def _add_config_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE",
                        help="YAML file of settings (flag names with - or _); flags override it")
    parser.add_argument("--preset", action=argparse.BooleanOptionalAction, default=True,
                        help="apply the tuned settings kept for --env, if any, beneath the "
                             "config file and flags (default: on; see a3c/presets.py)")


def _learner_parser(sub: Any) -> None:
    p = sub.add_parser("learner", help="run the learner (parameter server) of a run",
                       description="Run the learner: binds a ROUTER, holds the global model, "
                                   "decides when the run stops and writes the run folder.")
    _add_config_flag(p)
    add_fields(p, TrainConfig, "training")
    add_fields(p, LearnerOptions, "learner")
    p.set_defaults(func=cmd_learner)


def _worker_parser(sub: Any) -> None:
    p = sub.add_parser("worker", help="run worker process(es) that connect to a learner",
                       description="Run workers: each connects to the learner, receives the "
                                   "run's config and parameters, and sends gradients.")
    add_fields(p, WorkerOptions, "worker")
    p.set_defaults(func=cmd_worker)


def _launch_fields(p: argparse.ArgumentParser) -> None:
    _add_config_flag(p)
    add_fields(p, LaunchOptions, "launch")
    add_fields(p, TrainConfig, "training")
    add_fields(p, LearnerOptions, "learner")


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
    p.add_argument("--video", metavar="OUT.mp4", help="record the episodes' frames as an MP4")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second of the video")
    p.add_argument("--render", choices=["human"], default=None,
                   help="show the env in a window (needs a display)")
    p.add_argument("--picture", metavar="OUT.png",
                   help="spread trading: price, position and P&L of the last episode")
    p.set_defaults(func=cmd_play)


def _plot_parser(sub: Any) -> None:
    p = sub.add_parser("plot", help="plot learning curves of run folders",
                       description="Learning curves from metrics.csv: the training return "
                                   "smoothed, with a band, one line per run.")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders")
    p.add_argument("-o", "--output", default="curves.png", help="PNG to write")
    p.add_argument("--x", choices=["env_steps", "wall_s"], default="env_steps",
                   help="x axis (default: env_steps)")
    p.add_argument("--window", type=int, default=10, help="smoothing window in log rows")
    p.add_argument("--title", default=None, help="figure title")
    p.set_defaults(func=cmd_plot)


def _envs_parser(sub: Any) -> None:
    p = sub.add_parser("envs", help="list the env families, which are installed, examples",
                       description="The env families --env understands.")
    p.set_defaults(func=cmd_envs)


def cmd_play(ns: argparse.Namespace) -> int:
    from a3c.models import configure_torch
    from a3c.play import play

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


def cmd_plot(ns: argparse.Namespace) -> int:
    from a3c.plot import plot_runs

    labels = plot_runs(ns.runs, ns.output, x=ns.x, window=ns.window, title=ns.title)
    print(f"{ns.output}: {len(labels)} runs ({', '.join(labels)})")
    return 0


def cmd_envs(ns: argparse.Namespace) -> int:
    from envs import FAMILIES, installed

    for f in FAMILIES.values():
        state = "installed" if installed(f.name) else f"pip install 'a3c-zmq[{f.extra}]'"
        print(f"{f.name:<8} {f.what}\n         {state}; e.g. --env {', --env '.join(f.examples)}")
    return 0


def _keys_parser(sub: Any) -> None:
    p = sub.add_parser("keys", help="make CURVE keys for an authenticated, encrypted run",
                       description="Manage CURVE keys (see a3c/keys.py for the layout).")
    keys_sub = p.add_subparsers(dest="keys_command", required=True)
    gen = keys_sub.add_parser("generate", help="make the learner's pair and worker pairs",
                              description="Make DIR/learner.key[_secret], "
                                          "DIR/workers/worker-<i>.key[_secret] and the "
                                          "learner's allowlist DIR/allowed/. Existing keys are "
                                          "kept.")
    gen.add_argument("dir", metavar="DIR", help="keys folder")
    gen.add_argument("--workers", type=int, default=8, help="worker key pairs (default: 8)")
    gen.set_defaults(func=cmd_keys)


def cmd_keys(ns: argparse.Namespace) -> int:
    from a3c.keys import generate

    if ns.workers < 1:
        raise UserError("--workers must be >= 1")
    made = generate(ns.dir, ns.workers)
    print(f"{len(made)} key pairs made in {ns.dir}: give workers {ns.dir}/learner.key and "
          f"their own workers/worker-<i>.key_secret; the learner uses {ns.dir}/learner.key_secret"
          f" and admits the public keys in {ns.dir}/allowed/")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="a3c", description="Distributed asynchronous "
                                     "actor-learner training over ZeroMQ.")
    sub = parser.add_subparsers(dest="command", required=True)
    _learner_parser(sub)
    _worker_parser(sub)
    _eval_parser(sub)
    _play_parser(sub)
    _plot_parser(sub)
    _envs_parser(sub)
    _keys_parser(sub)
    launch = sub.add_parser("launch", help="start a learner and N workers and watch them",
                            description=LAUNCH_DESCRIPTION)
    _launch_fields(launch)
    launch.set_defaults(func=cmd_launch)
    return parser


LAUNCH_DESCRIPTION = ("Start one learner and --workers worker processes on this machine, "
                      "show a live status table, and stop when the run reaches "
                      "--target-return, --total-steps or --time-limit; then evaluate.")


def cmd_learner(ns: argparse.Namespace) -> int:
    values = file_values(ns, TrainConfig, LearnerOptions, LaunchOptions)
    base = base_values(ns, values)
    cfg = gather(ns, TrainConfig, values, base)
    lopts = gather(ns, LearnerOptions, values, base)
    return importlib.import_module("learner.main").run_learner(cfg, lopts)


def cmd_worker(ns: argparse.Namespace) -> int:
    opts = gather(ns, WorkerOptions, {})
    return importlib.import_module("workers.worker").run_worker(opts)


def cmd_launch(ns: argparse.Namespace) -> int:
    from a3c.launcher import launch

    values = file_values(ns, TrainConfig, LearnerOptions, LaunchOptions)
    base = base_values(ns, values)
    return launch(gather(ns, TrainConfig, values, base), gather(ns, LearnerOptions, values, base),
                  gather(ns, LaunchOptions, values, base))


def cmd_eval(ns: argparse.Namespace) -> int:
    from a3c.evaluate import evaluate_checkpoint
    from a3c.models import configure_torch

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
        print(f"{result['env']}: {result['mean']:.2f} +/- {result['std']:.2f} over "
              f"{result['episodes']} episodes (checkpoint {result['checkpoint']})")
    return 0


def run(argv: Sequence[str] | None, parser: argparse.ArgumentParser) -> int:
    ns = parser.parse_args(argv)
    try:
        return ns.func(ns)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        return 130


def main(argv: Sequence[str] | None = None) -> int:
    """The ``a3c`` command."""
    return run(argv, build_parser())


def launch_main(argv: Sequence[str] | None = None) -> int:
    """The ``launch`` command (the same as ``a3c launch``)."""
    parser = argparse.ArgumentParser(prog="launch", description=LAUNCH_DESCRIPTION)
    _launch_fields(parser)
    parser.set_defaults(func=cmd_launch)
    return run(argv, parser)


if __name__ == "__main__":
    sys.exit(main())
