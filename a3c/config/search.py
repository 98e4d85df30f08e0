"""The search spaces of ``a3c tune``, kept as data next to the presets: ``search/<algo>.yaml``
maps each setting to ``{low, high[, log]}`` (a float, an int where both bounds are ints) or
``{choices: [...]}``. A file given with ``--space`` has the same form and replaces the
algorithm's. Every setting is checked as the file is read: it must be a setting the algorithm
reads, and every value it can take must be one the setting accepts."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from a3c.config.algorithms import algorithm
from a3c.config.presets import setting_read
from a3c.config.settings import check_value, coerce
from a3c.errors import UserError

FOLDER = Path(__file__).with_name("search")


@dataclass(frozen=True)
class Dimension:
    """One setting's range: ``choices``, or ``low``..``high`` (log-uniform with ``log``)."""

    name: str
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    choices: tuple[Any, ...] = ()

    @property
    def integer(self) -> bool:
        return isinstance(self.low, int) and isinstance(self.high, int)

    def describe(self) -> str:
        if self.choices:
            return "one of " + ", ".join(map(str, self.choices))
        return f"{self.low:g} to {self.high:g}" + (", log scale" if self.log else "") + (
            ", integers" if self.integer else "")


def parse(algo: str, data: Any, where: str) -> list[Dimension]:
    """The dimensions of a space file's contents (UserError naming the file and key)."""
    if not isinstance(data, Mapping) or not data:
        raise UserError(f"{where}: a search space maps settings to {{low, high[, log]}} or "
                        f"{{choices: [...]}}")
    dims = []
    for name, spec in data.items():
        try:
            s = setting_read(algo, name, where)
        except ValueError as e:
            raise UserError(str(e)) from None
        if not isinstance(spec, Mapping) or not (set(spec) == {"choices"} or (
                {"low", "high"} <= set(spec) <= {"low", "high", "log"})):
            raise UserError(f"{where}: {name} needs {{low, high[, log]}} or {{choices: [...]}}")
        try:
            if "choices" in spec:
                choices = tuple(spec["choices"])
                if not choices:
                    raise ValueError("no choices")
                for c in choices:
                    check_value(s, coerce(s, c))
                dims.append(Dimension(name, choices=choices))
            else:
                low, high, log = spec["low"], spec["high"], bool(spec.get("log", False))
                if not all(isinstance(x, int | float) and not isinstance(x, bool)
                           for x in (low, high)) or not low < high or (log and low <= 0):
                    raise ValueError(f"bad range {low!r} to {high!r}"
                                     + (" (log needs low > 0)" if log else ""))
                for x in (low, high):
                    check_value(s, coerce(s, x))
                dims.append(Dimension(name, low, high, log))
        except (ValueError, UserError) as e:
            raise UserError(f"{where}: {name}: {e}") from None
    return dims


def space_for(algo: str, path: str | None = None) -> list[Dimension]:
    """``algo``'s search space, or the one in ``path`` (--space)."""
    file = Path(path) if path else FOLDER / f"{algorithm(algo).name}.yaml"
    if not file.is_file():
        raise UserError(f"no search space file {file}" if path else
                        f"{algo} has no search space (no {file.name}); give one with --space")
    try:
        data = yaml.safe_load(file.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise UserError(f"cannot read the search space {file}: {e}") from None
    return parse(algo, data, str(file))
