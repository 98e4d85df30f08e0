"""Per-env, per-algorithm hyperparameters, kept as data as rl-baselines3-zoo keeps them.

Each algorithm has one file, ``presets/<algo>.yaml``, keyed by env id and by env family. Its
``defaults`` entry is the algorithm's measured defaults (``--defaults measured``), with the
``defaults/<kind>`` entries over it for a kind of model or actions or an env family
(``kind_defaults_for``); every other entry is a preset. The layers, lowest first: dataclass
defaults < the measured defaults (or, with ``--defaults a3c-paper``, the dataclass defaults
alone, the A3C paper's) < the preset for (--env, --algo) < --config file < flags;
``--no-preset`` skips the preset. A preset is the a3c-paper settings it was measured over,
then ``pixel`` (for families of 84x84 frames), then the env's family, then the env id itself.
Presets are for speed, the defaults for correctness. The files are checked as they are read:
an unknown setting, one the algorithm does not read or a bad value is an error; a key that
names neither a family nor an env a family accepts is found by ``unknown_keys`` (the tests run
it: checking every env id needs the optional families installed).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml

from a3c.config.algorithms import ALGORITHMS, algorithm
from a3c.config.settings import SETTINGS, Setting, check_value, coerce, did_you_mean
from a3c.errors import UserError
from envs import FAMILIES, check_spec, family

FOLDER = Path(__file__).with_name("presets")
MEASURED = "defaults"  # the entry holding the algorithm's measured defaults
# entries over `defaults` for one kind of model: ``defaults/vector`` (an MLP on vector
# observations), ``defaults/image`` (a CNN, no LSTM), ``defaults/recurrent`` (--lstm); over
# those, one for the kind of actions: ``defaults/discrete``, ``defaults/continuous`` (a Box);
# over those, one for the env's family (envs.FAMILIES), e.g. ``defaults/mujoco``; all beneath
# presets, files and flags
KINDS = ("vector", "image", "recurrent")
ACTION_KINDS = ("discrete", "continuous")
KINDED = tuple(f"{MEASURED}/{k}" for k in KINDS + ACTION_KINDS)
PIXEL = "pixel"  # the entry beneath the families whose records say ``pixel``
PAPER = "a3c-paper"


def _copy(values: Mapping[str, Any]) -> dict[str, Any]:
    return {k: (dict(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v)
            for k, v in values.items()}


def setting_read(algo: str, name: str, where: str) -> Setting:
    """The setting ``name`` of a data file (a preset, a search space) at ``where``;
    ValueError unless it exists and ``algo`` reads it."""
    s = SETTINGS.get(name)
    if s is None:
        raise ValueError(f"{where} sets {name!r}, which is no setting"
                         f"{did_you_mean(name, SETTINGS)}")
    if not algorithm(algo).reads(s.group):
        raise ValueError(f"{where} sets {name!r}, which {algo} does not read")
    return s


def check_entry(algo: str, key: str, values: Any, where: str) -> None:
    """ValueError unless ``values`` maps settings ``algo`` reads to values they accept."""
    if not isinstance(values, Mapping):
        raise ValueError(f"{where}: {key} must map settings to values")
    for name, raw in values.items():
        s = setting_read(algo, name, f"{where}: {key}")
        check_value(s, coerce(s, raw))


@functools.cache
def entries(algo: str) -> dict[str, dict[str, Any]]:
    """The entries of ``algo``'s file by key (checked). Every algorithm has a file (an empty
    one holds no presets): a missing one is an installation without its package data."""
    path = FOLDER / f"{algo}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the presets of {algo!r} are not installed")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: must map env ids and families to settings")
    for key, values in data.items():
        check_entry(algo, str(key), values, str(path))
    return {str(k): dict(v) for k, v in data.items()}


def kinded(algo: str) -> list[str]:
    """The keys of ``algo``'s file above ``defaults``: the kinds of model and of actions
    (KINDED) and the families' (``defaults/<family>``)."""
    return [k for k in entries(algo) if k in KINDED or _family_key(k)]


def _family_key(key: str) -> bool:
    head, _, tail = key.partition("/")
    return head == MEASURED and tail in FAMILIES


def paper_settings() -> dict[str, Any]:
    """The dataclass defaults (the A3C paper's optimizer: RMSProp shared by the workers, alpha
    0.99, eps 0.1 inside the square root, lr 7e-4 annealed to 0, clipping at 40; the rest as
    in every version before 2026-12-16) of every setting that some algorithm's measured
    defaults change. ``--defaults a3c-paper`` puts them beneath everything, and every preset
    carries them beneath its own, since presets were measured over them."""
    names = sorted({k for a in ALGORITHMS for key in (MEASURED, *kinded(a))
                    for k in entries(a).get(key, {})})
    return {k: SETTINGS[k].default for k in names}


def defaults_for(algo: str, name: str) -> tuple[dict[str, Any], str]:
    """The defaults layer beneath presets, files and flags, and its label: the algorithm's
    measured defaults (``--defaults measured``) or the A3C paper's (``a3c-paper``)."""
    if name == PAPER:
        return paper_settings(), f"defaults {PAPER}"
    values = entries(algorithm(algo).name).get(MEASURED, {})
    return (_copy(values), f"defaults {algo}") if values else ({}, "")


def kind_settings(algo: str) -> set[str]:
    """The settings some entry of ``algo``'s for a kind of model or of actions or for an env
    family sets."""
    name = algorithm(algo).name
    table = entries(name)
    return {setting for key in kinded(name) for setting in table[key]}


def kind_defaults_for(algo: str, name: str, model: Callable[[], str | None],
                      actions: Callable[[], str | None], env: str
                      ) -> list[tuple[dict[str, Any], str]]:
    """The measured defaults of ``algo`` for the run's kind of model, then for its kind of
    actions, then for the family of ``env`` (each over the one before, all over
    ``defaults_for``'s), each with its label, e.g. ``defaults ppo/vector``, ``defaults
    ppo/continuous``, ``defaults ppo/mujoco``; none under ``--defaults a3c-paper``.
    ``model()`` and ``actions()`` (either may build the env) are asked only where ``algo`` has
    entries of that axis; the family is read from the spec's text."""
    table = entries(algorithm(algo).name)
    if name == PAPER:
        return []
    out = []
    axes = ((KINDS, model), (ACTION_KINDS, actions), (tuple(FAMILIES), lambda: _family(env)))
    for kinds, which in axes:
        if not any(f"{MEASURED}/{k}" in table for k in kinds):
            continue
        kind = which()
        values = table.get(f"{MEASURED}/{kind}", {}) if kind else {}
        if values:
            out.append((_copy(values), f"defaults {algo}/{kind}"))
    return out


def _family(env: str) -> str | None:
    """The name of ``env``'s family; None where no family accepts it (its error is the
    learner's to report, as for the other kinds)."""
    try:
        return family(env).name
    except UserError:
        return None


def preset_for(env: str, algo: str) -> tuple[dict[str, Any], str]:
    """The preset settings for ``env`` and ``algo`` and the label of the most specific entry
    they come from ('' and {}: none)."""
    table = entries(algorithm(algo).name)
    fam = family(env)
    keys = [k for k in ((PIXEL,) if fam.pixel else ()) + (fam.name, env) if k in table]
    if not keys:
        return {}, ""
    values = paper_settings()
    for key in keys:
        values.update(_copy(table[key]))
    top = keys[-1] if keys[-1] != PIXEL else fam.name
    return values, f"preset {top}/{algo}"


def unknown_keys(algo: str) -> list[str]:
    """Keys of ``algo``'s file that name neither an entry kind, a family nor an env a family
    claims (a misspelt env id would never be used)."""
    out = []
    known = {MEASURED, PIXEL, *kinded(algo), *FAMILIES}
    for key in entries(algo):
        if key in known:
            continue
        try:
            check_spec(key)
        except Exception:  # noqa: BLE001 - a UserError for an unknown spec, or its import
            out.append(key)
    return out
