"""The reference pages, generated from the code at build time (an mkdocs hook), so they cannot
drift from it: a page holds a marker such as ``<!-- reference: settings -->`` and the build puts
the generated Markdown in its place.

Markers: ``settings`` (every setting: flag, type, bounds, default, the algorithms that read it,
the presets that set it), ``options`` (the learner's, worker's and launcher's own flags),
``metrics`` (metrics.csv's and TensorBoard's columns, per algorithm), ``families`` (the env
families and their extras), ``cli`` (every command's ``--help``), ``algorithm NAME`` (one
algorithm's record, settings, metrics and presets) and ``algorithms`` (the table of records).
"""

from __future__ import annotations

import argparse
import json
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

MARKER = re.compile(r"<!-- reference: ([a-z]+)(?: ([a-z0-9_-]+))? -->")
WIDTH = "100"  # argparse wraps --help to $COLUMNS


def _cell(value: Any) -> str:
    if isinstance(value, list):
        text = ",".join(map(str, value))
    elif isinstance(value, dict):
        text = json.dumps(value)
    elif value == "":
        text = "''"
    else:
        text = str(value)
    return "`" + text.replace("|", "\\|") + "`"


def _text(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _bounds(meta: dict[str, Any]) -> str:
    parts = []
    if "choices" in meta:
        parts.append(" \\| ".join(f"`{c}`" for c in meta["choices"]))
    for key, sign in (("minimum", ">="), ("exclusive_minimum", ">"), ("maximum", "<=")):
        if key in meta:
            parts.append(f"{sign} {meta[key]}")
    return ", ".join(parts)


def _type(default: Any) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, list):
        return "ints"
    if isinstance(default, dict):
        return "JSON"
    return type(default).__name__


def _flag(setting: Any) -> str:
    flag = setting.flag
    return f"`{flag}`, `--no-{flag[2:]}`" if isinstance(setting.default, bool) else f"`{flag}`"


def preset_sources() -> dict[str, dict[str, list[str]]]:
    """For each setting, the preset entries that set it, by algorithm (``defaults``: its
    measured defaults)."""
    from a3c.config.algorithms import ALGORITHMS
    from a3c.config.presets import entries

    out: dict[str, dict[str, list[str]]] = {}
    for algo in ALGORITHMS:
        for key, values in entries(algo).items():
            for name in values:
                out.setdefault(name, {}).setdefault(algo, []).append(key)
    return out


def _set_by(by_algo: dict[str, list[str]], only: str | None) -> str:
    if only is not None:
        return ", ".join(by_algo.get(only, []))
    return "; ".join(f"{a}: " + ", ".join(keys) for a, keys in by_algo.items())


def _settings_table(names: list[str], sources: dict[str, dict[str, list[str]]],
                    only: str | None = None) -> list[str]:
    from a3c.config.algorithms import ALGORITHMS
    from a3c.config.settings import SETTINGS

    readers = only is None
    head = "| flag | default | what | type, bounds | " + ("read by | " if readers else "") + \
        ("set by presets |" if readers else f"set by {only}'s presets |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name in names:
        s = SETTINGS[name]
        users = [a for a, r in ALGORITHMS.items() if r.reads(s.group)]
        who = "every algorithm" if len(users) == len(ALGORITHMS) else ", ".join(users)
        bounds = _bounds(dict(s.field.metadata))
        row = [_flag(s), _cell(s.default), _text(s.help),
               _type(s.default) + (f", {bounds}" if bounds else "")]
        if readers:
            row.append(who)
        row.append(_set_by(sources.get(name, {}), only))
        lines.append("| " + " | ".join(row) + " |")
    return lines


def settings() -> str:
    from a3c.config.schema import GROUPS
    from a3c.config.settings import SETTINGS

    sources = preset_sources()
    out: list[str] = []
    for attr, title in [(None, "training"), *((g.attr, g.title) for g in GROUPS)]:
        names = [n for n, s in SETTINGS.items() if s.group == attr]
        out += [f"### {title}", "", *_settings_table(names, sources), ""]
    return "\n".join(out)


def options() -> str:
    from a3c.config.schema import LaunchOptions, LearnerOptions, WorkerOptions
    from a3c.config.settings import settings_of

    out: list[str] = []
    for cls, title in ((LearnerOptions, "the learner (`a3c learner`, `launch`)"),
                       (WorkerOptions, "a worker (`a3c worker`)"),
                       (LaunchOptions, "the launcher (`launch`)")):
        out += [f"### {title}", "", "| flag | default | what | type, bounds |",
                "|---|---|---|---|"]
        for s in settings_of(cls).values():
            bounds = _bounds(dict(s.field.metadata))
            out.append(f"| {_flag(s)} | {_cell(s.default)} | {_text(s.help)} | "
                       f"{_type(s.default)}{', ' + bounds if bounds else ''} |")
        out.append("")
    return "\n".join(out)


def metrics() -> str:
    from a3c.config.algorithms import ALGORITHMS
    from a3c.runs.metrics import CHARTS, EPISODE_COLUMNS, HELP, SHARED

    out = ["metrics.csv: `wall_s`, `env_steps`, `updates`, then one column per tag below (the "
           "same tags in TensorBoard, at the run's env steps). A cell is empty where the "
           "interval had no value.", "", "### every run", "", "| tag | what |", "|---|---|"]
    out += [f"| `{tag}` | {_text(HELP[tag])} |" for tag in (*CHARTS, *SHARED)]
    out += ["", "### per algorithm (`losses/*`, between the charts and the evaluation)", "",
            "| algorithm | tag | what |", "|---|---|---|"]
    for name, record in ALGORITHMS.items():
        out += [f"| {name} | `{m.tag}` | {_text(m.help)} |" for m in record.metrics]
    out += ["", "### episodes.csv", "", "One row per finished training episode: "
            + ", ".join(f"`{c}`" for c in EPISODE_COLUMNS) + " (`success` is 1 or 0 where "
            "the env reports `is_success`, else empty). TensorBoard also gets "
            "`charts/episode_return` and `charts/episode_length` per episode.", ""]
    return "\n".join(out)


def families() -> str:
    from envs import FAMILIES

    out = ["| family | what | examples | pip extra | pixel presets | one process per copy |",
           "|---|---|---|---|---|---|"]
    for name, f in sorted(FAMILIES.items(), key=lambda kv: kv[1].priority):
        extra = f"`pip install -e \".[{f.extra}]\"`" if f.extra else "(none)"
        ones = "per spec" if callable(f.one_per_process) else ("yes" if f.one_per_process
                                                               else "no")
        out.append(f"| `{name}` | {_text(f.what)} | "
                   + ", ".join(f"`{e}`" for e in f.examples)
                   + f" | {extra} | {'yes' if f.pixel else 'no'} | {ones} |")
    return "\n".join(out) + "\n"


def _help(parser: argparse.ArgumentParser) -> str:
    return "```text\n" + parser.format_help().rstrip() + "\n```\n"


def cli() -> str:
    from a3c.app import cli as app

    width = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH
    try:
        return _cli_pages(app)
    finally:  # the build's process (or a test's) keeps its own width
        if width is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = width


def _cli_pages(app: Any) -> str:
    top = app.build_parser([])
    out = ["### `launch`", "", "The same as `a3c launch`. Setting groups of algorithms other "
           "than `--algo`'s are accepted only where that algorithm reads them; this is "
           "`launch --help` for the default algorithm (`launch --algo ppo --help` lists PPO's "
           "groups; every setting is in [Settings](settings.md)).", "",
           _help(app.launch_parser([])), "### `a3c`", "", _help(top)]
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    for name, parser in sub.choices.items():
        if name == "launch":
            continue
        out += [f"### `a3c {name}`", "", _help(parser)]
        inner = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        for action in inner:
            for child, p in action.choices.items():
                out += [f"#### `a3c {name} {child}`", "", _help(p)]
    return "\n".join(out)


def _preset_notes(algo: str) -> dict[str, str]:
    """The one line above each entry of ``algo``'s presets file (what measured it)."""
    from a3c.config.presets import FOLDER

    notes: dict[str, str] = {}
    comment = ""
    for line in (FOLDER / f"{algo}.yaml").read_text().splitlines():
        if line.startswith("# "):
            comment = line[2:]
        elif line and not line[0].isspace() and not line.startswith("#"):
            notes[line.split(":")[0]] = comment
            comment = ""
    return notes


def algorithm(name: str) -> str:
    from a3c.config.algorithms import algorithm as record_of
    from a3c.config.presets import entries
    from a3c.config.schema import ALWAYS, GROUPS
    from a3c.config.settings import SETTINGS

    record = record_of(name)
    titles = {g.attr: g.title for g in GROUPS}
    sources = preset_sources()
    out = [f"`--algo {name}`: {record.summary}. Workers send **{record.payload}**; its learner "
           f"half is `{record.rule}`, its worker half `{record.agent}`, its model "
           f"`{record.model}`.", "", "### Its settings", "",
           "Besides the settings every algorithm reads (training, "
           + ", ".join(titles[g] for g in ALWAYS) + "; see [Settings](../reference/settings.md)):",
           ""]
    for group in record.groups:
        names = [n for n, s in SETTINGS.items() if s.group == group]
        out += [f"#### {titles[group]}", "", *_settings_table(names, sources, name), ""]
    out += ["### Its metrics", "", "| tag | what |", "|---|---|"]
    out += [f"| `{m.tag}` | {_text(m.help)} |" for m in record.metrics]
    table = entries(name)
    notes = _preset_notes(name)
    out += ["", "### Its presets", "", f"`a3c/config/presets/{name}.yaml`; `defaults` is "
            "its measured defaults, beneath every preset, and `defaults/KIND` those over it "
            "for a kind of model or of actions or for an env family.", "",
            "| entry | settings | measured |", "|---|---|---|"]
    for key, values in table.items():
        shown = ", ".join(f"`{k}={_cell(v)[1:-1]}`" for k, v in values.items())
        out.append(f"| `{key}` | {shown} | {_text(notes.get(key, ''))} |")
    return "\n".join(out) + "\n"


def algorithms() -> str:
    from a3c.config.algorithms import ALGORITHMS
    from a3c.config.settings import train_config

    out = ["| `--algo` | what | workers send | synchronous | page |", "|---|---|---|---|---|"]
    for name, r in ALGORITHMS.items():
        sync = "yes" if r.synchronous(train_config({"algo": name})) else "no"
        out.append(f"| `{name}` | {_text(r.summary)} | {r.payload} | {sync} | "
                   f"[{name}]({name}.md) |")
    return "\n".join(out) + "\n"


GENERATORS: dict[str, Callable[..., str]] = {
    "settings": settings, "options": options, "metrics": metrics, "families": families,
    "cli": cli, "algorithm": algorithm, "algorithms": algorithms,
}


def render(markdown: str) -> str:
    """``markdown`` with every marker replaced by what it names (KeyError for an unknown one)."""
    def one(m: re.Match[str]) -> str:
        make = GENERATORS[m.group(1)]
        return make(m.group(2)) if m.group(2) else make()

    return MARKER.sub(one, markdown)


def on_page_markdown(markdown: str, **kwargs: Any) -> str:
    """mkdocs hook: fill the page's markers."""
    return render(markdown)


def main() -> None:
    """Print a page with its markers filled: ``python docs/hooks/reference.py PAGE.md``."""
    import sys

    print(render(Path(sys.argv[1]).read_text()))


if __name__ == "__main__":
    main()
