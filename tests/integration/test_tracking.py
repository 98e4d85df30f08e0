"""--wandb PROJECT mirrors the metrics, the config and the summary to Weights & Biases, here in
its offline mode (no network): the run file wandb writes is read back record by record."""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import pytest

from a3c.config.presets import entries
from tests.helpers import cli, free_port

pytestmark = pytest.mark.slow

BLOCK = 32 * 1024
HEADER = 7  # b":W&B", a 2-byte magic and a version byte


def wandb_records(path: Path) -> list:
    """The protobuf records of a .wandb file (LevelDB's log format: 32 KiB blocks of records,
    each a 4-byte checksum, a 2-byte length, a type: full, or first/middle/last of a split)."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    assert data[:4] == b":W&B"
    out, pos, parts = [], HEADER, b""
    while pos + 7 <= len(data):
        left = BLOCK - pos % BLOCK
        if left < 7:  # a block's tail too short for a record header is padding
            pos += left
            continue
        length, kind = struct.unpack("<HB", data[pos + 4:pos + 7])
        chunk = data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind == 0 and length == 0:
            continue
        parts += chunk
        if kind in (1, 4):  # full, or the last part
            record = pb.Record()
            record.ParseFromString(parts)
            out.append(record)
            parts = b""
    return out


def test_wandb_offline_run_holds_the_metrics_config_and_summary(tmp_path):
    pytest.importorskip("wandb", reason="the wandb extra is part of [all]")
    run_dir = tmp_path / "run"
    proc = cli("launch", "--workers", "2", "--plain", "--run-dir", str(run_dir), "--bind",
               f"tcp://127.0.0.1:{free_port()}", "--wandb", "a3c-test", "--eval-episodes", "2",
               "--target-return", "none", "--total-steps", "300000",
               env={"WANDB_MODE": "offline", "WANDB_SILENT": "true",
                    "HOME": str(tmp_path)}, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    (path,) = (run_dir / "wandb").glob("offline-run-*/run-*.wandb")
    records = wandb_records(path)
    def items(updates) -> dict:  # "charts/SPS" travels as the nested key ["charts", "SPS"]
        return {i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in updates}

    kinds = [r.WhichOneof("record_type") for r in records]
    history = [items(r.history.item) for r, k in zip(records, kinds, strict=True) if k == "history"]
    config = {k: v for r, kind in zip(records, kinds, strict=True) if kind in ("run", "config")
              for k, v in items((r.run.config if kind == "run" else r.config).update).items()}
    final = {k: v for r, kind in zip(records, kinds, strict=True) if kind == "summary"
             for k, v in items(r.summary.update).items()}
    steps = [h["_step"] for h in history if "charts/SPS" in h]
    assert len(steps) >= 2 and steps == sorted(steps)  # one row per metrics row, by env step
    assert config["algo"] == "a3c" and config["env"] == "CartPole-v1"
    # the resolved config: the preset's value, not the default
    lr = entries("a3c")["CartPole-v1"]["lr"]
    assert config["optim"]["lr"] == lr != entries("a3c")["defaults"]["lr"]
    assert final["stop_reason"] == "total_steps" and final["env_steps"] == summary["env_steps"]
    assert path.parent.name.endswith(summary["run_id"])
    assert not os.environ.get("WANDB_API_KEY")  # nothing could have left this machine
