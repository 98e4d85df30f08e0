"""Settings by their flat names: coercion, validation, YAML files, and the nested config.

Users name every setting flat (``--lr``, ``t_max`` in a YAML file or a preset); ``TrainConfig``
keeps them in groups (``cfg.optim.lr``). This module is the one map between the two: each flat
name belongs to one group (or to the top level), and its field's metadata holds its help,
choices and bounds. Resolving a run's values from their layers (defaults < preset < file <
flags) is ``a3c.config.resolve``'s job; parsing argv is the CLI's.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

from a3c.config.algorithms import algorithm
from a3c.config.schema import (
    ALWAYS,
    GROUPS,
    LearnerOptions,
    RankOptions,
    ShardOptions,
    TrainConfig,
    WorkerOptions,
)
from a3c.errors import UserError, closest
from a3c.wire.transport import check_address, is_loopback

T = TypeVar("T")
GROUP_ATTRS = frozenset(g.attr for g in GROUPS)


@dataclass(frozen=True)
class Setting:
    """One flat setting: its name, its group in TrainConfig (None: top level) and its field."""

    name: str
    group: str | None
    field: dataclasses.Field

    @property
    def flag(self) -> str:
        return flag_of(self.field)

    @property
    def help(self) -> str:
        return str(self.field.metadata.get("help", ""))

    @property
    def default(self) -> Any:
        return field_default(self.field)


def _settings() -> dict[str, Setting]:
    out: dict[str, Setting] = {}
    groups = {g.attr: g for g in GROUPS}
    for f in dataclasses.fields(TrainConfig):
        inner = [(f.name, g) for g in dataclasses.fields(groups[f.name].cls)] \
            if f.name in groups else [(None, f)]
        for group, g in inner:
            if g.name in out:
                raise RuntimeError(f"setting {g.name!r} is defined twice")
            out[g.name] = Setting(g.name, group, g)
    return out


SETTINGS: dict[str, Setting] = _settings()


def flag_of(f: dataclasses.Field) -> str:
    """The command-line spelling of a field (``--async`` for ``asynchronous``)."""
    return str(f.metadata.get("flag", "--" + f.name.replace("_", "-")))


def flag(name: str) -> str:
    """The command-line spelling of the setting ``name`` of any config class."""
    s = SETTINGS.get(name)
    return s.flag if s is not None else "--" + name.replace("_", "-")


def field_default(f: dataclasses.Field) -> Any:
    """A field's default value (calling its factory if it has one)."""
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()  # type: ignore[operator]


def settings_of(cls: type) -> dict[str, Setting]:
    """The flat settings of ``TrainConfig`` or of one of the small option classes."""
    if cls is TrainConfig:
        return SETTINGS
    return {f.name: Setting(f.name, None, f) for f in dataclasses.fields(cls)}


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


def coerce(s: Setting, raw: Any) -> Any:
    """Convert a value from YAML or argv to the type of setting ``s``."""
    default = s.default
    try:
        if s.name == "target_return":
            return target_value(raw)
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
        if isinstance(raw, (str, int, float)):
            return str(raw)
        raise ValueError
    except (ValueError, TypeError, json.JSONDecodeError):
        kind = type(default).__name__
        if isinstance(default, dict):
            kind = "JSON object"
        elif isinstance(default, list):
            kind = "comma-separated integers"
        raise UserError(f"{s.flag} expects {kind}, got {raw!r}") from None


def check_value(s: Setting, value: Any) -> None:
    """Check the choices and bounds declared in a setting's metadata."""
    meta = s.field.metadata
    if "choices" in meta and value not in meta["choices"]:
        raise UserError(f"{s.flag} must be one of {', '.join(meta['choices'])}, got {value!r}")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    if isinstance(value, float) and not math.isfinite(value):
        raise UserError(f"{s.flag} must be finite, got {value!r}")
    if "minimum" in meta and value < meta["minimum"]:
        raise UserError(f"{s.flag} must be >= {meta['minimum']}, got {value!r}")
    if "maximum" in meta and value > meta["maximum"]:
        raise UserError(f"{s.flag} must be <= {meta['maximum']}, got {value!r}")
    if "exclusive_minimum" in meta and value <= meta["exclusive_minimum"]:
        raise UserError(f"{s.flag} must be > {meta['exclusive_minimum']}, got {value!r}")


# stable-baselines3's names for our settings, which its users type first
SB3_NAMES = {"learning_rate": "lr", "ent_coef": "entropy_coef", "vf_coef": "value_coef",
             "n_envs": "envs_per_worker", "n_steps": "t_max", "n_epochs": "epochs",
             "clip_range": "clip_coef", "total_timesteps": "total_steps",
             "learning_starts": "learning_starts", "target_update_interval": "target_update",
             "exploration_final_eps": "eps_end", "exploration_fraction": "eps_fraction",
             "normalize_advantage": "norm_adv", "use_sde": "state_dependent_std"}


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """' (did you mean X?)' for a mistyped setting name, or ''."""
    key = name.replace("-", "_")
    known = set(known)
    if key in SB3_NAMES and SB3_NAMES[key] in known:
        return f" (did you mean {SB3_NAMES[key]}, stable-baselines3's {key}?)"
    close = closest(key, known)
    return f" (did you mean {close}?)" if close else ""


def _coerced(cls: type, values: Mapping[str, Any]) -> dict[str, Any]:
    table = settings_of(cls)
    out: dict[str, Any] = {}
    for key, raw in values.items():
        name = key.replace("-", "_")
        if name not in table:
            raise UserError(f"unknown setting {key!r}{did_you_mean(key, table)}")
        out[name] = coerce(table[name], raw)
        check_value(table[name], out[name])
    return out


def train_config(values: Mapping[str, Any]) -> TrainConfig:
    """A validated TrainConfig from flat names (or dashed flag names) to raw values."""
    flat = _coerced(TrainConfig, values)
    top: dict[str, Any] = {}
    inner: dict[str, dict[str, Any]] = {g.attr: {} for g in GROUPS}
    for name, value in flat.items():
        group = SETTINGS[name].group
        (top if group is None else inner[group])[name] = value
    cfg = TrainConfig(**top, **{g.attr: g.cls(**inner[g.attr]) for g in GROUPS})
    validate(cfg)
    return cfg


def options(cls: type[T], values: Mapping[str, Any]) -> T:
    """One of the small option classes (LearnerOptions, ...) from flat values, validated."""
    obj = cls(**_coerced(cls, values))
    validate_options(obj)
    return obj


def validate(cfg: TrainConfig) -> None:
    """Raise UserError naming the first bad value (bounds are checked while coercing)."""

    algo = algorithm(cfg.algo)
    for s in SETTINGS.values():  # also for configs built in code, not from flat values
        check_value(s, value_of(cfg, s.name))
    hidden = cfg.model.hidden
    if not hidden or not all(isinstance(h, int) and h > 0 for h in hidden):
        raise UserError(f"--hidden must be positive integers, got {hidden!r}")
    if not isinstance(cfg.env_kwargs, dict):
        raise UserError("--env-kwargs must be a JSON object")
    target_value(cfg.stop.target_return)
    if cfg.run.heartbeat_timeout <= cfg.run.heartbeat_interval:
        raise UserError("--heartbeat-timeout must be longer than --heartbeat-interval")
    if algo.synchronous(cfg) and cfg.ac.sync_timeout >= cfg.run.heartbeat_timeout:
        raise UserError(f"--sync-timeout ({cfg.ac.sync_timeout:g}s) must be shorter than "
                        f"--heartbeat-timeout ({cfg.run.heartbeat_timeout:g}s): a step that "
                        "waits as long as a silent worker is remembered would forget a "
                        "healthy one that is merely late")


def validate_options(obj: Any) -> None:
    """Bounds of an option class's fields, and the addresses it names."""

    for s in settings_of(type(obj)).values():
        check_value(s, getattr(obj, s.name))
    if isinstance(obj, LearnerOptions):
        check_address(obj.bind, "--bind")
        if not is_loopback(obj.bind) and not obj.insecure and not obj.keys:
            raise UserError(f"--bind {obj.bind} would expose the learner beyond this host "
                            "without authentication: pass --keys DIR (a3c keys generate DIR), "
                            "or --insecure to accept that")
        if obj.learners > 1:
            check_address(obj.learners_bind, "--learners-bind")
            if not is_loopback(obj.learners_bind) and not obj.insecure:
                raise UserError(f"--learners-bind {obj.learners_bind}: the learners' own "
                                "traffic (torch.distributed) is not encrypted or "
                                "authenticated; pass --insecure to accept that on a trusted "
                                "network")
        if obj.learners > 1 and obj.learner_shards > 1:
            raise UserError("--learners and --learner-shards: one or the other (data-parallel "
                            "learners for ppo and impala, shards for a3c and pg)")
    elif isinstance(obj, WorkerOptions):
        check_address(obj.connect, "--connect")
    elif isinstance(obj, RankOptions):
        check_address(obj.connect, "--connect")
    elif isinstance(obj, ShardOptions):
        check_address(obj.connect, "--connect")
        check_address(obj.bind, "--bind")
        if not is_loopback(obj.bind) and not obj.insecure and not obj.keys:
            raise UserError(f"--bind {obj.bind} would expose the shard beyond this host "
                            "without authentication: pass --keys DIR (the learner's), or "
                            "--insecure to accept that")


def value_of(cfg: TrainConfig, name: str) -> Any:
    """The value of the flat setting ``name`` in ``cfg``."""
    group = SETTINGS[name].group
    return getattr(cfg if group is None else getattr(cfg, group), name)


def flatten(cfg: TrainConfig) -> dict[str, Any]:
    """Every setting of ``cfg`` by its flat name."""
    return {name: value_of(cfg, name) for name in SETTINGS}


def nested(cfg: TrainConfig, groups: Iterable[str] | None = None) -> dict[str, Any]:
    """``cfg`` as a plain dict: top-level settings, then one map per group (only ``groups``,
    when given, besides those that always apply)."""
    out = dataclasses.asdict(cfg)
    if groups is not None:
        keep = {*groups, *ALWAYS}
        out = {k: v for k, v in out.items() if k not in GROUP_ATTRS or k in keep}
    return out


def flat_values(data: Mapping[str, Any]) -> dict[str, Any]:
    """Flat setting names from a mapping that may nest groups (config.yaml) or not (a user's
    file, a config.yaml written before groups existed); dashes become underscores."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = str(key).replace("-", "_")
        if name in GROUP_ATTRS and isinstance(value, Mapping):
            out.update({str(k).replace("-", "_"): v for k, v in value.items()})
        else:
            out[name] = value
    return out


def from_dict(data: Mapping[str, Any]) -> TrainConfig:
    """Rebuild a TrainConfig sent in a welcome or stored in a checkpoint or config.yaml
    (nested or flat), ignoring keys this version does not know."""
    return train_config({k: v for k, v in flat_values(data).items() if k in SETTINGS})


def load_yaml(path: str) -> dict[str, Any]:
    """A YAML mapping of settings (flat or grouped) by flat name; ``-`` reads standard input."""

    if path == "-":
        text, where = sys.stdin.read(), "on standard input"
    else:
        p = Path(path)
        if not p.is_file():
            raise UserError(f"config file {path} does not exist")
        text, where = p.read_text(), path
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as e:
        raise UserError(f"config file {where} is not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise UserError(f"config file {where} must hold a mapping of settings")
    return flat_values(data)


def to_argv(obj: Any) -> list[str]:
    """Flags that rebuild one of the small option classes exactly (a worker's children)."""
    argv = []
    for name, s in settings_of(type(obj)).items():
        value = getattr(obj, name)
        if isinstance(value, bool):
            argv.append(s.flag if value else "--no-" + s.flag[2:])
        else:
            argv.append(f"{s.flag}={value!r}" if isinstance(value, float) else
                        f"{s.flag}={value}")
    return argv
