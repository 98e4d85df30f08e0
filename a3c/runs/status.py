"""Rendering the learner's status (status.json) as a rich table or as plain log lines.

Plain lines are ``key=value`` pairs separated by spaces, so logs stay machine-parseable.
"""

from __future__ import annotations

from typing import Any

from rich.console import Group
from rich.progress_bar import ProgressBar
from rich.table import Table


def _fmt(v: Any, digits: int = 1) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _ret(v: Any) -> str:
    """A return or target with the digits that tell them apart (0.8999 is not 0.9)."""
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return _fmt(v)
    return f"{v:.0f}" if abs(v) >= 1000 else f"{v:.4g}"


def progress(status: dict[str, Any]) -> tuple[float, str]:
    """Fraction toward the nearest stop rule, and that rule's name."""
    best, name = status.get("env_steps", 0) / max(status.get("total_steps") or 1, 1), "steps"
    limit = status.get("time_limit") or 0
    if limit and status.get("wall_s", 0) / limit > best:
        best, name = status["wall_s"] / limit, "time"
    target, mean = status.get("target"), status.get("return_window")
    if target and mean is not None and target > 0 and mean / target > best:
        best, name = mean / target, "return"
    return min(max(best, 0.0), 1.0), name


def plain_line(status: dict[str, Any]) -> str:
    """One parseable line: state, counters, rates, return and workers."""
    fields = {
        "state": status.get("state"),
        "wall_s": _fmt(status.get("wall_s")),
        "env_steps": status.get("env_steps"),
        "sps": _fmt(status.get("sps"), 0),
        "updates": status.get("updates"),
        "updates_per_s": _fmt(status.get("updates_per_s")),
        "return": _ret(status.get("return_window")),
        "target": _ret(status.get("target")),
        "episodes": status.get("episodes"),
        "staleness": _fmt(status.get("staleness"), 2),
        "rejected": sum((status.get("rejected") or {}).values()),
        "workers": len(status.get("workers") or []),
    }
    slow = [w.get("slow_s") or 0.0 for w in status.get("workers") or []
            if w.get("state") == "slow"]
    if slow:  # workers inside one long env step: how many, the longest so far
        fields["slow"] = len(slow)
        fields["slow_s"] = _fmt(max(slow))
    if status.get("env_errors"):  # envs made again after a fault
        fields["env_errors"] = status["env_errors"]
    if status.get("action_std") is not None:  # a Gaussian policy's spread
        fields["action_std"] = _fmt(status["action_std"], 3)
    ev = status.get("evaluation")
    if isinstance(ev, dict):  # episodes played of an evaluation running now
        fields["eval"] = f"{ev.get('done')}/{ev.get('total')}"
        fields["eval_s"] = _fmt(ev.get("elapsed_s"))
        if ev.get("kind") == "confirm":
            fields["eval"] += "(confirm)"
    checks = status.get("confirmations") or []
    if checks:  # evaluations that judged the window's reaching the target
        fields["confirmations"] = len(checks)
        fields["last_check"] = _ret(checks[-1].get("eval_mean"))
    return " ".join(f"{k}={v}" for k, v in fields.items())


def parse_plain_line(line: str) -> dict[str, str]:
    """The inverse of ``plain_line`` (values stay strings)."""
    return dict(part.split("=", 1) for part in line.split() if "=" in part)


def rich_table(status: dict[str, Any], processes: dict[str, str]) -> Any:
    """A rich renderable: progress toward the stop rule, run totals, one row per worker."""

    frac, rule = progress(status)
    head = Table.grid(padding=(0, 2))
    ev = status.get("evaluation")
    where = f"{frac * 100:5.1f}% toward the {rule} limit"
    if isinstance(ev, dict):
        where = (f"{ev.get('kind')} evaluation: {ev.get('done')}/{ev.get('total')} episodes, "
                 f"{_fmt(ev.get('elapsed_s'))}s")
    head.add_row(f"[bold]{status.get('algo', '?')}[/] on [bold]{status.get('env', '?')}[/]",
                 f"state: {status.get('state', 'starting')}", where)
    checks = status.get("confirmations") or []
    if checks:  # evaluations that judged the window's reaching the target
        last = checks[-1]
        verdict = "confirmed" if last.get("passed") else "not confirmed"
        head.add_row("", f"target checks: {len(checks)}",
                     f"last at {last.get('env_steps', 0):,} steps: "
                     f"{_ret(last.get('eval_mean'))} ({verdict})")
    bar = ProgressBar(total=1.0, completed=frac, width=60)
    totals = Table(box=None, show_header=True, header_style="bold")
    cols = ["wall s", "steps", "steps/s", "updates", "upd/s", "return", "target", "episodes",
            "stale", "rejected"]
    row = [_fmt(status.get("wall_s")), f"{status.get('env_steps', 0):,}",
           _fmt(status.get("sps"), 0), f"{status.get('updates', 0):,}",
           _fmt(status.get("updates_per_s")), _ret(status.get("return_window")),
           _ret(status.get("target")), str(status.get("episodes", 0)),
           _fmt(status.get("staleness"), 2), str(sum((status.get("rejected") or {}).values()))]
    if status.get("env_errors"):  # envs made again after a fault
        cols.append("env errors")
        row.append(str(status["env_errors"]))
    if status.get("action_std") is not None:  # a Gaussian policy's spread
        cols.append("action std")
        row.append(_fmt(status["action_std"], 3))
    for col in cols:
        totals.add_column(col, justify="right")
    totals.add_row(*row)
    workers = Table(box=None, show_header=True, header_style="bold")
    for col in ("worker", "process", "state", "steps", "steps/s", "episodes", "last return",
                "lag"):
        workers.add_column(col, justify="right")
    seen = set()
    for w in status.get("workers") or []:
        seen.add(w["name"])
        state = w["state"]
        if state == "slow" and w.get("slow_s") is not None:  # inside one long env step
            state = f"slow ({w['slow_s']:.0f}s step)"
        workers.add_row(w["name"], processes.get(w["name"], "-"), state,
                        f"{w['steps']:,}", _fmt(w["sps"], 0), str(w["episodes"]),
                        _fmt(w["last_return"]), str(w["version_lag"]))
    for name, proc in processes.items():
        if name not in seen and name != "learner":
            workers.add_row(name, proc, "not joined", "-", "-", "-", "-", "-")
    return Group(head, bar, totals, workers)
