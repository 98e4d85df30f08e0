"""A run's configuration from its layers, with where each value came from.

defaults (the dataclasses', then the algorithm's measured ones or a named profile, by
``--defaults``, then the measured ones for the run's kind of model, ``model_kind``, and of
actions, ``action_kind``) < preset
for (--env, --algo) (or, resuming, the run's own config.yaml) < the
``--config`` file < flags. ``a3c config`` prints the result; ``launch`` and ``a3c learner``
run it. A dict setting (``env_kwargs``) merges key by key across the layers (a flag's
``{"crop": null}`` keeps a preset's ``frame_stack``). Settings of groups the algorithm does
not read are refused when a user gives them (a flag or a file), so ``--epochs`` on an A3C
run is an error, not silently ignored.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from a3c.config.algorithms import ALGORITHMS, algorithm, check_learner_split
from a3c.config.presets import defaults_for, kind_defaults_for, kind_settings, preset_for
from a3c.config.schema import GROUPS, LaunchOptions, LearnerOptions, TrainConfig
from a3c.config.settings import (
    SETTINGS,
    check_value,
    coerce,
    did_you_mean,
    flag,
    flat_values,
    flatten,
    nested,
    options,
    settings_of,
    train_config,
)
from a3c.errors import UserError
from envs import EnvKinds, env_kinds

DEFAULT = "default"
FLAG = "flag"


@dataclass
class Resolved:
    """The resolved config and options, and the source of every setting by flat name."""

    cfg: TrainConfig
    learner: LearnerOptions = field(default_factory=LearnerOptions)
    launch: LaunchOptions = field(default_factory=LaunchOptions)
    sources: dict[str, str] = field(default_factory=dict)

    def yaml(self) -> str:
        """The config as ``--config`` reads it: top-level settings, the groups the algorithm
        reads, and the learner's options."""
        data = {**nested(self.cfg, algorithm(self.cfg.algo).groups),
                "learner": dataclasses.asdict(self.learner)}
        return yaml.safe_dump(data, sort_keys=False)


def read_run_config(folder: str) -> dict[str, Any]:
    """A run folder's config.yaml by flat setting names."""
    path = Path(folder) / "config.yaml"
    if not path.is_file():
        raise UserError(f"--resume {folder}: not a run folder (no config.yaml)")
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise UserError(f"{path} is not a mapping of settings")
    return flat_values(_lift_learner(data))


def _lift_learner(data: Mapping[str, Any]) -> dict[str, Any]:
    """config.yaml keeps the learner's options in their own map; settings are flat."""
    out = {k: v for k, v in data.items() if k != "learner"}
    if isinstance(data.get("learner"), Mapping):
        out.update(data["learner"])
    return out


def file_settings(values: Mapping[str, Any], path: str) -> dict[str, Any]:
    """The settings of a --config file, checked against every config class."""
    values = _lift_learner(values)
    known = {n for cls in (TrainConfig, LearnerOptions, LaunchOptions) for n in settings_of(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        named = ", ".join(f"{u}{did_you_mean(u, known)}" for u in unknown)
        raise UserError(f"config file {path} has unknown settings: {named}")
    return dict(values)


def resolve(flags: Mapping[str, Any], *, file: Mapping[str, Any] | None = None,
            file_label: str = "", preset: bool = True) -> Resolved:
    """Resolve the layers; ``flags`` and ``file`` map flat names to raw values."""
    file = dict(file or {})
    flags = _auto_resume({**file, **flags}, flags)
    given = {**file, **flags}
    layers: list[tuple[str, Mapping[str, Any]]] = []
    if given.get("resume"):
        folder = str(given["resume"])
        run = read_run_config(folder)
        _check_resumed_defaults(folder, run, given)
        layers.append((f"run {folder}", {**run, "run_dir": folder, "resume": folder}))
    else:
        env = str(given.get("env", TrainConfig.env))
        algo = algorithm(str(given.get("algo", TrainConfig.algo))).name
        named = _defaults_named(given)
        layers.append(defaults_for(algo, named)[::-1])
        if preset:
            layers.append(preset_for(env, algo)[::-1])
    _check_file_values(file, file_label)
    layers += [(f"--config {file_label}", file), (FLAG, flags)]
    values, sources = _merge(layers)
    if not given.get("resume") and not kind_settings(algo) <= set(given):
        # the defaults of the run's kind of model and of actions, decided on every other
        # layer, sit on the measured defaults (a3c.config.presets.kind_defaults_for); where
        # the file and flags set all they set (the learner's resolved --config -), the env
        # is not built to decide (a user's env may allow one construction per process)
        kinds = kind_layers(algo, named, values)
        if kinds:
            values, sources = _merge([layers[0], *(k[::-1] for k in kinds), *layers[1:]])
    cfg = train_config({k: v for k, v in values.items() if k in SETTINGS})
    _check_groups(cfg.algo, given, sources)

    def pick(cls: type) -> dict[str, Any]:
        names = settings_of(cls)
        return {k: v for k, v in values.items() if k in names}

    out = Resolved(cfg, options(LearnerOptions, pick(LearnerOptions)),
                   options(LaunchOptions, pick(LaunchOptions)))
    check_learner_split(cfg, out.learner.learner_shards, out.learner.learners,
                        out.learner.device)
    out.sources = {name: sources.get(name, DEFAULT)
                   for cls in (TrainConfig, LearnerOptions, LaunchOptions)
                   for name in settings_of(cls)}
    return out


def _merge(layers: list[tuple[str, Mapping[str, Any]]]) -> tuple[dict[str, Any], dict[str, str]]:
    """The raw values of ``layers`` (lowest first) and the label each came from."""
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for label, layer in layers:
        for name, raw in layer.items():
            source = label
            setting = SETTINGS.get(name)  # launch and learner options are not settings
            if setting and isinstance(setting.default, dict) and values.get(name):  # key by key
                raw = {**coerce(setting, values[name]), **coerce(setting, raw)}
                source = f"{sources[name]} < {label}"
            values[name], sources[name] = raw, source
    return values, sources


def kind_layers(algo: str, named: str, values: Mapping[str, Any]
                ) -> list[tuple[dict[str, Any], str]]:
    """The measured defaults (and labels) of ``algo`` under ``--defaults named`` for the kinds
    of model and of actions the merged raw ``values`` make and their env's family
    (presets.kind_defaults_for)."""
    layers = kind_defaults_for(algo, named, lambda: model_kind(values),
                               lambda: action_kind(values),
                               str(values.get("env", TrainConfig.env)))
    kinds = _env_kinds(values) if any("norm_obs" in layer for layer, _ in layers) else None
    if kinds is not None and not kinds.vectors:
        # a measured default, not a user's ask: observations with no vector entry (FrozenLake's
        # Discrete states) have nothing to normalize, where --norm-obs is an error
        layers = [({k: v for k, v in layer.items() if k != "norm_obs"}, label)
                  for layer, label in layers]
    return layers


def model_kind(values: Mapping[str, Any]) -> str | None:
    """The kind of model the merged raw ``values`` make (a3c.config.presets.KINDS):
    ``recurrent`` with an LSTM, else ``image`` when the env's observations are (or hold)
    images, else ``vector``; None when the env cannot be looked at here (its error is the
    learner's to report, as without kinds)."""
    if coerce(SETTINGS["lstm"], values.get("lstm", SETTINGS["lstm"].default)):
        return "recurrent"
    kinds = _env_kinds(values)
    return kinds[0] if kinds else None


def action_kind(values: Mapping[str, Any]) -> str | None:
    """The kind of actions of the env the merged raw ``values`` name
    (a3c.config.presets.ACTION_KINDS): ``continuous`` for a Box, else ``discrete``; None when
    the env cannot be looked at here."""
    kinds = _env_kinds(values)
    return kinds[1] if kinds else None


def _env_kinds(values: Mapping[str, Any]) -> EnvKinds | None:
    """envs.env_kinds of the env ``values`` name, once per env and kwargs in a process (launch
    resolves twice, its help then the run, and asks both kinds: one build); None when it
    raises (any failure of a user's env: no kind, no guess)."""
    try:
        kwargs = coerce(SETTINGS["env_kwargs"], values.get("env_kwargs") or {})
        spec = str(values.get("env", TrainConfig.env))
        key = (spec, repr(sorted(kwargs.items())))
        if key not in _KINDS:
            _KINDS[key] = env_kinds(spec, kwargs)
    except Exception:  # noqa: BLE001 - any failure of a user's env: no kind, no guess
        return None
    return _KINDS[key]


_KINDS: dict[tuple[str, str], EnvKinds] = {}  # (env, its kwargs) -> envs.env_kinds


def _defaults_named(given: Mapping[str, Any]) -> str:
    """The --defaults profile that flags and file name (checked), else the default one."""
    which = coerce(SETTINGS["defaults"], given.get("defaults", TrainConfig.defaults))
    check_value(SETTINGS["defaults"], which)
    return str(which)


def _check_resumed_defaults(folder: str, run: Mapping[str, Any],
                            given: Mapping[str, Any]) -> None:
    """A resumed run keeps its settings: its config.yaml is the bottom layer, so another
    ``--defaults`` would change nothing but the name it records. Refused, not ignored."""
    if "defaults" not in given:
        return
    wanted = _defaults_named(given)
    had = run.get("defaults", TrainConfig.defaults)
    if wanted != had:
        raise UserError(f"--defaults {wanted}: the run in {folder} was started with --defaults "
                        f"{had}, and a resumed run keeps its settings (its config.yaml); give "
                        "the settings to change as their own flags, or start a new run")


AUTO = "auto"


def _auto_resume(given: Mapping[str, Any], flags: Mapping[str, Any]) -> Mapping[str, Any]:
    """``--resume auto --run-dir DIR``: resume DIR's run if it has one (its config.yaml, with or
    without checkpoints yet), else start a new run there. So one command line can be restarted
    as it is (a container's restart policy, a requeued batch job) and never loses a run."""
    if str(given.get("resume", "")) != AUTO:
        return flags
    folder = str(given.get("run_dir") or "")
    if not folder:
        raise UserError("--resume auto needs --run-dir DIR: the folder to resume, or to start "
                        "the run in when it holds none")
    holds = (Path(folder) / "config.yaml").is_file()
    return {**flags, "resume": folder if holds else ""}


def _check_file_values(file: Mapping[str, Any], label: str) -> None:
    """A bad value in a --config file is named with the file it is in."""
    for cls in (TrainConfig, LearnerOptions, LaunchOptions):
        table = settings_of(cls)
        for name, raw in file.items():
            if name in table:
                try:
                    check_value(table[name], coerce(table[name], raw))
                except UserError as e:
                    raise UserError(f"config file {label}: {e}") from None


def _check_groups(algo: str, given: Mapping[str, Any], sources: Mapping[str, str]) -> None:
    """Refuse a setting the user gave that ``algo`` does not read."""
    record = algorithm(algo)
    titles = {g.attr: g.title for g in GROUPS}
    for name in given:
        s = SETTINGS.get(name)
        if s is None or record.reads(s.group):
            continue
        users = [a.name for a in ALGORITHMS.values() if a.reads(s.group)]
        raise UserError(f"{flag(name)} ({sources[name]}) is a {titles[str(s.group)]} setting, "
                        f"read by {', '.join(users)}; --algo {algo} does not use it")


def describe(r: Resolved) -> str:
    """The resolved config as a table, group by group: name, value, source."""
    record = algorithm(r.cfg.algo)
    values = flatten(r.cfg)
    rows: list[tuple[str, list[str]]] = []
    titles = [(None, "training"), *((g.attr, g.title) for g in GROUPS)]
    for attr, title in titles:
        if not record.reads(attr):
            continue
        names = [n for n, s in SETTINGS.items() if s.group == attr]
        rows.append((title, names))
    width = max(len(n) for n in SETTINGS) + 2
    base = (f"the run's config.yaml ({r.learner.resume})" if r.learner.resume
            else f"defaults < --defaults {r.cfg.defaults} (< its kinds of model and actions, "
            "its family) < preset")
    lines = [f"# {r.cfg.algo} on {r.cfg.env}: {base} < --config < flags"]
    for title, names in rows:
        lines.append(f"{title}:")
        for n in names:
            lines.append(f"  {n:<{width}}{_show(values[n]):<28} {r.sources.get(n, DEFAULT)}")
    lines.append("learner:")
    for n in settings_of(LearnerOptions):
        lines.append(f"  {n:<{width}}{_show(getattr(r.learner, n)):<28} "
                     f"{r.sources.get(n, DEFAULT)}")
    return "\n".join(lines)


def _show(value: Any) -> str:
    if isinstance(value, list):
        return ",".join(map(str, value))
    if isinstance(value, dict):

        return json.dumps(value)
    if value == "":
        return "''"
    return str(value)
