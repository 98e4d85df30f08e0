"""Checkpoints that survive crashes.

Each checkpoint is one file written atomically (a3c.runs.folder.atomic_write). ``index.json`` lists
the kept files with their SHA-256, newest last; it is the pointer to the latest good one and
is itself replaced atomically after the file it names is on disk. Loading verifies the
checksum and falls back to the previous good file when the newest is damaged.

Each checkpoint also carries a digest of its own contents (``digest``: SHA-256 over every
tensor's dtype, shape and bytes and every other value, key by key), so a file is verified
without its index: a deleted or damaged index is rebuilt from the files that verify, and a
``.pt`` loaded directly is checked too. A model whose weights are not finite (a diverged run)
is not loaded either.
"""

from __future__ import annotations

import hashlib
import io
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from a3c.errors import UserError
from a3c.runs.folder import atomic_write, read_json, write_json

INDEX = "index.json"


DIGEST = "digest"
CKPT_NAME = re.compile(r"ckpt-(\d+)\.pt")


def content_digest(payload: Any) -> str:
    """SHA-256 over a checkpoint's contents as torch.load gives them back: dict keys in order
    of their text, each tensor's dtype, shape and bytes, other values by repr."""
    h = hashlib.sha256()

    def feed(x: Any) -> None:
        if isinstance(x, torch.Tensor):
            t = x.detach().cpu().contiguous()
            h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
            # a 0-d tensor (a count) is viewed as one element: its bytes, as any other's
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        elif isinstance(x, dict):
            h.update(b"D%d" % len(x))
            for k in sorted(x, key=repr):
                h.update(repr(k).encode())
                feed(x[k])
        elif isinstance(x, (list, tuple)):
            h.update(b"L%d" % len(x))
            for v in x:
                feed(v)
        else:
            h.update(repr(x).encode())

    feed(payload)
    return h.hexdigest()


def on_cpu(x: Any) -> Any:
    """``x`` with every tensor in it on the CPU (a GPU learner's state, saved so that any
    machine loads it)."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu()
    if isinstance(x, dict):
        return {k: on_cpu(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(on_cpu(v) for v in x)
    return x


def encode_checkpoint(payload: dict[str, Any]) -> bytes:
    """The bytes of a checkpoint file: ``payload`` with its content digest inside."""
    buf = io.BytesIO()
    payload = on_cpu(payload)
    torch.save({**payload, DIGEST: content_digest(payload)}, buf)
    return buf.getvalue()


def save_checkpoint(folder: Path, payload: dict[str, Any], updates: int, keep: int) -> Path:
    """Write ``payload`` as ckpt-<updates>.pt, update the index, prune to ``keep`` files."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    data = encode_checkpoint(payload)
    name = f"ckpt-{updates:09d}.pt"
    atomic_write(folder / name, data)
    index = _read_index(folder)
    if index is None:  # lost or damaged: rebuilt from the files, so none is dropped
        index = rebuild_index(folder, lambda text: None)
    entries = [e for e in index if e["file"] != name]
    entries.append({"file": name, "sha256": hashlib.sha256(data).hexdigest(),
                    "updates": updates, "bytes": len(data)})
    kept, dropped = entries[-keep:], entries[:-keep]
    write_json(folder / INDEX, {"checkpoints": kept})
    for e in dropped:
        (folder / e["file"]).unlink(missing_ok=True)
    return folder / name


def _read_index(folder: Path) -> list[dict[str, Any]] | None:
    """The index's entries; None when it is missing or not an index (truncated, garbled)."""
    index = read_json(folder / INDEX)
    if not isinstance(index, dict) or not isinstance(index.get("checkpoints"), list):
        return None
    return [e for e in index["checkpoints"]
            if isinstance(e, dict) and isinstance(e.get("file"), str)
            and isinstance(e.get("sha256"), str)]


def _entries(folder: Path) -> list[dict[str, Any]]:
    return _read_index(folder) or []


def has_checkpoints(folder: Path) -> bool:
    """Whether a checkpoints folder holds anything a resume would read."""
    return bool(checkpoint_files(folder)) or (Path(folder) / INDEX).exists()


def checkpoint_files(folder: Path) -> list[Path]:
    """The ckpt-<updates>.pt files of a folder, oldest first."""
    found = [(int(m.group(1)), f) for f in Path(folder).glob("ckpt-*.pt")
             if (m := CKPT_NAME.fullmatch(f.name))]
    return [f for _, f in sorted(found)]


def _entry(f: Path, data: bytes) -> dict[str, Any]:
    m = CKPT_NAME.fullmatch(f.name)
    return {"file": f.name, "sha256": hashlib.sha256(data).hexdigest(),
            "updates": int(m.group(1)) if m else 0, "bytes": len(data)}


def rebuild_index(folder: Path, say: Any) -> list[dict[str, Any]]:
    """A new index.json from the checkpoint files that verify (their digest inside), oldest
    first; says what it did. The entries it wrote."""
    folder = Path(folder)
    entries, unusable = [], []
    for f in checkpoint_files(folder):
        try:
            data = _read(f)
            _load_bytes(data, None)
            entries.append(_entry(f, data))
        except Unusable as err:
            unusable.append(f"{f.name} ({err})")
    if entries or unusable:
        write_json(folder / INDEX, {"checkpoints": entries})
        skipped = f"; left out: {', '.join(unusable)}" if unusable else ""
        say(f"{folder / INDEX} was missing or damaged: rebuilt it from {len(entries)} "
            f"checkpoint files that verify{skipped}")
    return entries


def tidy(folder: Path, say: Any) -> None:
    """After a crash: remove half-written temp files; index a complete checkpoint newer than
    the index's newest (written just before a crash, its index update lost); delete the older
    unindexed ones (a prune the crash interrupted) and any that do not verify."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    for tmp in folder.glob(".*.tmp"):
        tmp.unlink(missing_ok=True)
        say(f"removed {tmp.name}, a checkpoint write a crash interrupted")
    index = _read_index(folder)
    if index is None:
        if checkpoint_files(folder):
            rebuild_index(folder, say)
        return
    known = {e["file"] for e in index}
    newest = max((e.get("updates", 0) for e in index), default=-1)
    adopted = []
    for f in checkpoint_files(folder):
        if f.name in known:
            continue
        try:
            data = _read(f)
            _load_bytes(data, None)
            entry: dict[str, Any] | None = _entry(f, data)
        except Unusable:
            entry = None
        usable = entry is not None
        if entry is not None and entry["updates"] > newest:
            adopted.append(entry)
            say(f"indexed {f.name}, a complete checkpoint whose index update a crash lost")
        else:
            f.unlink(missing_ok=True)
            say(f"removed {f.name}, an unindexed checkpoint "
                + ("a crash left before it was pruned" if usable else "that does not verify"))
    if adopted:
        write_json(folder / INDEX, {"checkpoints": index + adopted})


ZIP_MAGIC = b"PK\x03\x04"  # torch.save writes a zip archive


class Unusable(Exception):
    """A file that is no checkpoint to load; the message says what it is, in a few words."""


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as e:
        raise Unusable(f"unreadable ({e.strerror})") from None


def _load_file(path: Path, sha256: str | None) -> dict[str, Any]:
    return _load_bytes(_read(path), sha256)


def _load_bytes(data: bytes, sha256: str | None) -> dict[str, Any]:
    """The checkpoint in ``data``, verified (Unusable, saying what it is, otherwise)."""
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
    digest = obj.pop(DIGEST, None)
    if digest is not None and digest != content_digest(obj):
        raise Unusable("damaged: its contents do not match the digest written inside it")
    model = obj["model"]
    if isinstance(model, dict) and not all(
            torch.isfinite(t).all() for t in model.values()
            if isinstance(t, torch.Tensor) and t.is_floating_point()):
        raise Unusable("its weights hold NaN or infinite values (the run diverged before it "
                       "was saved)")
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
        entries = _read_index(p)
        if entries is None:
            entries = rebuild_index(p, say)
        if not entries:
            raise UserError(f"no usable checkpoint in {p}" if checkpoint_files(p)
                            else f"no checkpoint in {p}")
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
