"""index.json is not the only way in: each checkpoint carries a digest of its own contents,
so a deleted or truncated index is rebuilt from the files that verify, a .pt loaded directly
is verified, NaN weights are refused, and crash leftovers are tidied."""

from __future__ import annotations

import json
import shutil
import zipfile

import pytest
import torch

from a3c.errors import UserError
from a3c.runs.checkpoint import (
    INDEX,
    content_digest,
    load_checkpoint,
    save_checkpoint,
    tidy,
)
from tests.helpers import cli, free_port


def payload(step: float) -> dict:
    return {"model": {"w": torch.full((3, 2), step), "b": torch.zeros(2)},
            "optimizer": {"state": {0: {"step": 3, "sq": torch.ones(4)}}},
            "config": {"algo": "a3c", "model": {"hidden": [16]}}, "counters": {"updates": step}}


@pytest.fixture
def folder(tmp_path):
    f = tmp_path / "checkpoints"
    for u in (10, 20, 30):
        save_checkpoint(f, payload(u), u, keep=5)
    return f


def test_the_digest_covers_every_value():
    base = content_digest(payload(1.0))
    assert content_digest(payload(1.0)) == base
    changed = payload(1.0)
    changed["optimizer"]["state"][0]["step"] = 4
    assert content_digest(changed) != base
    changed = payload(1.0)
    changed["model"]["w"][0, 0] = 1.0 + 1e-7
    assert content_digest(changed) != base


@pytest.mark.parametrize("damage", ["deleted", "truncated", "garbled"])
def test_a_lost_index_is_rebuilt_from_the_files_that_verify(folder, damage):
    index = folder / INDEX
    if damage == "deleted":
        index.unlink()
    elif damage == "truncated":
        index.write_bytes(index.read_bytes()[:40])
    else:
        index.write_text('{"checkpoints": 7}')
    (folder / "ckpt-000000020.pt").write_bytes(b"PK\x03\x04 half a file")
    said = []
    loaded = load_checkpoint(folder.parent, log=said.append)
    assert loaded.path.name == "ckpt-000000030.pt" and loaded.payload["counters"]["updates"] == 30
    assert len(said) == 1 and "rebuilt it from 2 checkpoint files that verify" in said[0]
    assert "ckpt-000000020.pt" in said[0]  # named as left out
    rebuilt = json.loads(index.read_text())["checkpoints"]
    assert [e["file"] for e in rebuilt] == ["ckpt-000000010.pt", "ckpt-000000030.pt"]
    save_checkpoint(folder, payload(40), 40, keep=5)  # the next write keeps them all
    assert len(json.loads(index.read_text())["checkpoints"]) == 3


def flip_tensor_byte(path):
    """Change one byte of tensor data inside the torch zip (the archive stays readable)."""
    with zipfile.ZipFile(path) as z:
        names = [n for n in z.namelist() if "/data/" in n]
        infos = {i.filename: i for i in z.infolist()}
    info = infos[sorted(names)[0]]
    raw = bytearray(path.read_bytes())
    h = info.header_offset  # the local header's own name and extra lengths
    start = h + 30 + int.from_bytes(raw[h + 26:h + 28], "little") + int.from_bytes(
        raw[h + 28:h + 30], "little")
    raw[start] ^= 0x40
    path.write_bytes(bytes(raw))


def test_a_pt_file_is_verified_without_its_index(folder):
    (folder / INDEX).unlink()
    f = folder / "ckpt-000000030.pt"
    flip_tensor_byte(f)
    with pytest.raises(UserError, match="do not match the digest written inside it"):
        load_checkpoint(f)
    assert load_checkpoint(folder / "ckpt-000000020.pt").payload["counters"]["updates"] == 20


def test_nan_weights_are_refused_and_the_previous_checkpoint_used(folder):
    bad = payload(40.0)
    bad["model"]["w"][1, 1] = float("nan")
    path = save_checkpoint(folder, bad, 40, keep=5)
    with pytest.raises(UserError, match="NaN or infinite"):
        load_checkpoint(path)
    said = []
    assert load_checkpoint(folder, log=said.append).path.name == "ckpt-000000030.pt"
    assert "NaN or infinite" in said[0]


def test_tidy_removes_crash_leftovers_and_indexes_a_complete_newer_file(folder):
    (folder / ".ckpt-000000040.pt.abc.tmp").write_bytes(b"half")
    shutil.copy(folder / "ckpt-000000010.pt", folder / "ckpt-000000005.pt")  # unpruned, older
    save_checkpoint(folder, payload(50), 50, keep=5)
    index = json.loads((folder / INDEX).read_text())
    index["checkpoints"] = index["checkpoints"][:-1]  # the crash lost this index update
    (folder / INDEX).write_text(json.dumps(index))
    said = []
    tidy(folder, said.append)
    assert not list(folder.glob("*.tmp")) and not (folder / "ckpt-000000005.pt").exists()
    files = [e["file"] for e in json.loads((folder / INDEX).read_text())["checkpoints"]]
    assert files[-1] == "ckpt-000000050.pt" and "ckpt-000000005.pt" not in files
    assert len(said) == 3, said


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("runs") / "run"
    cli("launch", "--workers", "1", "--plain", "--run-dir", str(run_dir), "--bind",
        f"tcp://127.0.0.1:{free_port()}", "--total-steps", "30000", "--target-return", "none",
        "--checkpoint-every", "0.3", "--eval-episodes", "0", timeout=180, check=True)
    return run_dir


@pytest.mark.slow
def test_resume_and_eval_go_on_without_index_json(finished_run, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(finished_run, copy)
    (copy / "checkpoints" / INDEX).unlink()
    proc = cli("eval", "--checkpoint", str(copy), "--episodes", "2", "--json", check=True)
    assert "rebuilt it from" in proc.stderr
    (copy / "checkpoints" / INDEX).write_text('{"checkpoints": [')  # truncated
    proc = cli("learner", "--resume", str(copy), "--bind", f"tcp://127.0.0.1:{free_port()}",
               "--total-steps", "1", "--eval-episodes", "0", check=True)
    assert "rebuilt it from" in proc.stdout and "resumed from" in proc.stdout


@pytest.mark.slow
def test_eval_of_a_diverged_checkpoint_is_one_line(finished_run, tmp_path):
    newest = load_checkpoint(finished_run).payload
    newest.pop("digest", None)
    for t in newest["model"].values():
        t.fill_(float("nan"))
    path = tmp_path / "diverged.pt"
    torch.save(newest, path)
    proc = cli("eval", "--checkpoint", str(path), "--episodes", "1")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"error: checkpoint {path} cannot be loaded: its weights hold NaN or infinite values "
        "(the run diverged before it was saved)"]
