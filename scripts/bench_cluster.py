#!/usr/bin/env python
"""Benchmark: A3C over the simulated cluster (scripts/netns_cluster.sh: the learner in one
network namespace, a worker in each of two others, CURVE on) with 0, 5 and 20 ms of added
delay (scripts/tcp_proxy.py), against the same run on loopback; on CartPole and on a pixel
env. Each configuration trains for ``--seconds`` with the stop rule off.

Reported per configuration (medians over the logged rows after the first 5 s): env steps/s,
updates/s, the share of worker time spent waiting on the wire, and bytes per update; and
bytes per update with float16 on the wire. Needs root and iproute2.

    sudo python scripts/bench_cluster.py [--seconds 30] [--envs CartPole-v1,PongNoFrameskip-v4]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchlib import ROOT, launch, series  # noqa: E402

PY = [sys.executable, "-m", "a3c.app.cli"]
NETNS = str(ROOT / "scripts" / "netns_cluster.sh")


def medians(rows: list[dict]) -> dict[str, float]:
    out = {}
    for key, name in (("charts/SPS", "sps"), ("charts/updates_per_s", "updates_per_s"),
                      ("transport/worker_wait_frac", "wait"),
                      ("transport/bytes_per_update", "bytes_per_update")):
        values = [v for w, v in series(rows, key) if w > 5]
        out[name] = statistics.median(values) if values else float("nan")
    return out


def cluster_run(tmp: Path, env: str, seconds: float, delay_ms: float | None,
                wire: str) -> dict[str, float]:
    """One run in the namespaces; ``delay_ms`` None connects the workers directly."""
    prefix = f"a3cb{uuid.uuid4().hex[:4]}"
    subprocess.run([NETNS, "up", "--hosts", "3", "--prefix", prefix], check=True,
                   capture_output=True)
    keys = tmp / f"keys-{prefix}"
    subprocess.run([*PY, "keys", "generate", str(keys), "--workers", "2"], check=True,
                   capture_output=True, cwd=ROOT)
    run_dir = tmp / f"run-{prefix}"

    def ns(i: int, cmd: list[str], log: str) -> subprocess.Popen:
        return subprocess.Popen(["ip", "netns", "exec", f"{prefix}-h{i}", *cmd],
                                stdout=open(tmp / f"{prefix}-{log}.log", "w"),
                                stderr=subprocess.STDOUT, cwd=ROOT)

    procs = []
    try:
        learner = ns(0, [*PY, "learner", "--bind", "tcp://0.0.0.0:5555", "--keys", str(keys),
                         "--run-dir", str(run_dir), "--env", env, "--target-return", "none",
                         "--time-limit", str(seconds), "--eval-episodes", "0",
                         "--wire-dtype", wire], "learner")
        procs.append(learner)
        port = 5555
        if delay_ms is not None:
            port = 6000
            procs.append(ns(0, [sys.executable, str(ROOT / "scripts" / "tcp_proxy.py"),
                                "--listen", "10.77.0.1:6000", "--target", "127.0.0.1:5555",
                                "--delay-ms", str(delay_ms)], "proxy"))
        for i in (0, 1):
            procs.append(ns(i + 1, [*PY, "worker", "--connect", f"tcp://10.77.0.1:{port}",
                                    "--keys", str(keys), "--key-name", f"worker-{i}",
                                    "--index", str(i)], f"worker{i}"))
        learner.wait(seconds + 120)
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        subprocess.run([NETNS, "down", "--prefix", prefix], capture_output=True)
    import csv

    with (run_dir / "metrics.csv").open() as f:
        return medians(list(csv.DictReader(f)))


def loopback_run(tmp: Path, env: str, seconds: float, wire: str) -> dict[str, float]:
    run = launch(tmp / f"loop-{uuid.uuid4().hex[:4]}", "--workers", "2", "--env", env,
                 "--target-return", "none", "--time-limit", str(seconds), "--eval-episodes",
                 "0", "--wire-dtype", wire, "--bind", "tcp://127.0.0.1:5594",
                 timeout=seconds + 180)
    return medians(run.rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--envs", default="CartPole-v1,PongNoFrameskip-v4")
    p.add_argument("--delays", default="0,5,20")
    a = p.parse_args()
    if os.geteuid() != 0:
        sys.exit("bench_cluster: needs root (network namespaces)")
    tmp = Path(tempfile.mkdtemp(prefix="bench-cluster-"))
    delays = [float(d) for d in a.delays.split(",")]
    for env in a.envs.split(","):
        print(f"== {env}: A3C, 2 workers, {a.seconds:g} s per configuration")
        print(f"{'configuration':<28} {'env steps/s':>12} {'updates/s':>10} "
              f"{'wire wait':>10} {'bytes/update':>13}")
        rows = [("loopback", loopback_run(tmp, env, a.seconds, "float32"))]
        rows.append(("netns, direct", cluster_run(tmp, env, a.seconds, None, "float32")))
        for d in delays:
            rows.append((f"netns, proxy +{d:g} ms", cluster_run(tmp, env, a.seconds, d,
                                                                 "float32")))
        rows.append((f"netns, proxy +{delays[-1]:g} ms, fp16",
                     cluster_run(tmp, env, a.seconds, delays[-1], "float16")))
        base = rows[0][1]["sps"]
        for name, m in rows:
            print(f"{name:<28} {m['sps']:>12,.0f} {m['updates_per_s']:>10.1f} "
                  f"{m['wait']:>10.1%} {m['bytes_per_update']:>13,.0f}"
                  f"   ({m['sps'] / base:.2f} of loopback)")
        print(json.dumps({name: m for name, m in rows}))
        time.sleep(1)


if __name__ == "__main__":
    main()
