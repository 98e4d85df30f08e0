"""Checkpoints that survive crashes.

Each checkpoint is one file written atomically (a3c.runs.atomic_write). ``index.json`` lists
the kept files with their SHA-256, newest last; it is the pointer to the latest good one and
is itself replaced atomically after the file it names is on disk. Loading verifies the
checksum and falls back to the previous good file when the newest is damaged.
"""

from __future__ import annotations

import hashlib
import io
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from a3c.errors import UserError
from a3c.runs import atomic_write, read_json, write_json

INDEX = "index.json"


def save_checkpoint(folder: Path, payload: dict[str, Any], updates: int, keep: int) -> Path:
    """Write ``payload`` as ckpt-<updates>.pt, update the index, prune to ``keep`` files."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(payload, buf)
    data = buf.getvalue()
    name = f"ckpt-{updates:09d}.pt"
    atomic_write(folder / name, data)
    entries = [e for e in _entries(folder) if e["file"] != name]
    entries.append({"file": name, "sha256": hashlib.sha256(data).hexdigest(),
                    "updates": updates, "bytes": len(data)})
    kept, dropped = entries[-keep:], entries[:-keep]
    write_json(folder / INDEX, {"checkpoints": kept})
    for e in dropped:
        (folder / e["file"]).unlink(missing_ok=True)
    return folder / name


def _entries(folder: Path) -> list[dict[str, Any]]:
    index = read_json(folder / INDEX)
    if not isinstance(index, dict) or not isinstance(index.get("checkpoints"), list):
        return []
    return [e for e in index["checkpoints"]
            if isinstance(e, dict) and isinstance(e.get("file"), str)
            and isinstance(e.get("sha256"), str)]


ZIP_MAGIC = b"PK\x03\x04"  # torch.save writes a zip archive


class Unusable(Exception):
    """A file that is no checkpoint to load; the message says what it is, in a few words."""


def _load_file(path: Path, sha256: str | None) -> dict[str, Any]:
    try:
        data = path.read_bytes()
    except OSError as e:
        raise Unusable(f"unreadable ({e.strerror})") from None
    if sha256 is not None and hashlib.sha256(data).hexdigest() != sha256:
        raise Unusable(f"damaged: {len(data):,} bytes that do not match the checksum its "
                       "index holds (truncated or changed after it was written)")
    if not data.startswith(ZIP_MAGIC):
        raise Unusable("not a checkpoint (not a file torch.save wrote)")
    try:
        obj = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types on damaged archives
        if "Weights only load failed" in str(e):
            raise Unusable("not a checkpoint of this project: it holds Python objects beside "
                           "tensors, which are not loaded (they could run code)") from None
        raise Unusable(f"damaged or truncated ({len(data):,} bytes)") from None
    if not isinstance(obj, dict) or "model" not in obj or "config" not in obj:
        raise Unusable("not a checkpoint of this project (a torch file without a model and "
                       "its config)")
    return obj


@dataclass
class Loaded:
    """A loaded checkpoint, its file, and the newer files skipped as damaged."""

    payload: dict[str, Any]
    path: Path
    damaged: list[Path]


def load_checkpoint(path: str | Path, log: Any = None) -> Loaded:
    """The checkpoint at ``path``: a .pt file, a checkpoints folder, or a run folder.

    For a folder, the newest good checkpoint in its index; damaged ones are reported and
    skipped. Raises UserError when nothing loadable is found.
    """
    say = log or (lambda text: print(text, file=sys.stderr))
    p = Path(path)
    if p.name == INDEX and p.is_file():  # the index names its folder
        p = p.parent
    if p.is_dir() and (p / "checkpoints").is_dir():
        p = p / "checkpoints"
    if p.is_dir():
        entries = _entries(p)
        if not entries:
            raise UserError(f"no checkpoint index in {p}")
        damaged: list[Path] = []
        for e in reversed(entries):
            f = p / e["file"]
            try:
                return Loaded(_load_file(f, e["sha256"]), f, damaged)
            except Unusable as err:
                say(f"checkpoint {f} is unusable ({err}); trying the previous one")
                damaged.append(f)
        raise UserError(f"no usable checkpoint in {p}")
    if not p.is_file():
        raise UserError(f"checkpoint {p} does not exist")
    entries = _entries(p.parent)
    known = {e["file"]: e["sha256"] for e in entries}
    try:
        return Loaded(_load_file(p, known.get(p.name)), p, [])
    except Unusable as err:
        good = _newest_good(p.parent, entries, skip=p.name)
        hint = f"; the newest good checkpoint beside it is {good}" if good else ""
        raise UserError(f"checkpoint {p} cannot be loaded: {err}{hint}") from None


def _newest_good(folder: Path, entries: list[dict[str, Any]], skip: str) -> Path | None:
    for e in reversed(entries):
        if e["file"] != skip:
            try:
                _load_file(folder / e["file"], e["sha256"])
                return folder / e["file"]
            except Unusable:
                continue
    return None


def set_aside(damaged: list[Path]) -> None:
    """Drop damaged checkpoints from their index and rename them ``*.damaged`` (kept for a
    post-mortem, never loaded again)."""
    for f in damaged:
        folder = f.parent
        entries = [e for e in _entries(folder) if e["file"] != f.name]
        write_json(folder / INDEX, {"checkpoints": entries})
        if f.exists():
            f.rename(f.with_name(f.name + ".damaged"))


def latest_checkpoint(folder: Path) -> Path | None:
    """The newest checkpoint the index names, if any."""
    entries = _entries(Path(folder))
    return Path(folder) / entries[-1]["file"] if entries else None
