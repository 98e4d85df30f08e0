"""How A3C scales with workers, and how many workers one learner can serve.

    python scripts/bench_scaling.py scaling [--max-workers N] [--seeds 1,2] [--env CartPole-v1]
    python scripts/bench_scaling.py scaling --env PongNoFrameskip-v4 --minutes 3
    python scripts/bench_scaling.py ceiling [--senders 3] [--seconds 20] [--dtypes float32,float16]
    python scripts/bench_scaling.py ceiling --device cuda --json    (one JSON line a cell, no table)
    python scripts/bench_scaling.py scaling --workers 1,4,8,15 --json
    python scripts/bench_scaling.py ceiling --shards 1,2 --dtypes float32 --json
    python scripts/bench_scaling.py learners --learners 1,2 [--env CartPole-v1] [--json]

``scaling`` launches 1, 2, 4, ... N workers (N: the cores less one, or --max-workers) and
prints env steps/s, updates/s, the seconds to the target (CartPole: 475; with --minutes, a
time-limited run whose final return is reported instead) and the efficiency against one
worker: steps/s(w) / (w * steps/s(1)), the median over the seeds.

``ceiling`` measures the parameter server alone. A real learner runs the Pong CNN-LSTM
(PongNoFrameskip-v4's preset); synthetic senders replay one precomputed gradient of that model
(a real backward pass) over the real wire, as fast as the learner answers, each with the
version of the parameters it was last sent, and read the parameters back, as A3C workers do.
It prints gradients applied per second and bytes per second per wire dtype, and how many Pong
workers that serves at the gradient rate of one real Pong worker measured in the same run
(--worker-seconds; 0 skips it and uses --worker-rate).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts.benchlib import ROOT, launch  # noqa: E402

PONG = "PongNoFrameskip-v4"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- scaling ------------------------------------------------------------------------------------

def worker_counts(most: int) -> list[int]:
    counts, w = [], 1
    while w < most:
        counts.append(w)
        w *= 2
    return counts + [most]


def scaling(args: argparse.Namespace) -> None:
    most = args.max_workers or max(1, (os.cpu_count() or 2) - 1)
    counts = [int(w) for w in args.workers.split(",")] if args.workers else worker_counts(most)
    seeds = [int(s) for s in args.seeds.split(",")]
    pong = args.minutes > 0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for w in counts:
            cells = []
            for seed in seeds:
                run_dir = Path(tmp) / f"w{w}-s{seed}"
                stop = (["--time-limit", str(args.minutes * 60), "--target-return", "none"]
                        if pong else ["--target-return", "475", "--total-steps", "3000000"])
                r = launch(run_dir, "--env", args.env, "--workers", str(w), "--seed", str(seed),
                           "--bind", "tcp://127.0.0.1:*", "--eval-episodes", "0", *stop,
                           "--device", args.device,
                           timeout=args.minutes * 60 + 600 if pong else 900)
                s = r.summary
                cells.append({"sps": s["env_steps"] / s["wall_s"],
                              "ups": s["updates"] / s["wall_s"],
                              "solve_s": s["wall_s"] if s["solved"] else None,
                              "ret": s.get("return_window")})
            med = {k: statistics.median(c[k] for c in cells) for k in ("sps", "ups")}
            solved = [c["solve_s"] for c in cells if c["solve_s"] is not None]
            rets = [c["ret"] for c in cells if c["ret"] is not None]
            rows.append({"workers": w, **med,
                         "solve_s": statistics.median(solved) if solved else None,
                         "solved": f"{len(solved)}/{len(cells)}",
                         "ret": statistics.median(rets) if rets else None})
            print(json.dumps({"env": args.env, **rows[-1]}), flush=True)
    if args.json:
        return
    base = rows[0]["sps"]
    print(f"\n{args.env}, seeds {args.seeds}, medians; efficiency = steps/s(w) / (w x steps/s(1))")
    print(f"{'workers':>7} {'env steps/s':>12} {'updates/s':>10} {'to target':>10} "
          f"{'solved':>6} {'return':>7} {'speed-up':>8} {'efficiency':>10}")
    for r in rows:
        solve = f"{r['solve_s']:.1f}s" if r["solve_s"] is not None else "-"
        ret = f"{r['ret']:.1f}" if r["ret"] is not None else "-"
        print(f"{r['workers']:>7} {r['sps']:>12,.0f} {r['ups']:>10,.1f} {solve:>10} "
              f"{r['solved']:>6} {ret:>7} {r['sps'] / base:>7.2f}x "
              f"{r['sps'] / (r['workers'] * base):>10.2f}")


# ---- the parameter server's ceiling ------------------------------------------------------------

def pong_gradient(path: Path) -> int:
    """One real gradient of the Pong CNN-LSTM (its actor-critic loss on random frames), saved
    as .npy; returns the parameter count."""
    import numpy as np
    import torch

    from a3c.config.resolve import resolve
    from a3c.nn.models import build_model
    from envs import env_info

    cfg = resolve({"env": PONG, "algo": "a3c"}).cfg
    info = env_info(cfg.env, cfg.env_kwargs)
    model = build_model(cfg, info.observation_space, info.action_space)
    torch.manual_seed(0)
    t, n = cfg.t_max, 4
    obs = torch.randint(0, 255, (t + 1, n, *info.observation_space.shape), dtype=torch.uint8)
    scores, values = model.unroll(obs, model.initial_state(n), torch.ones(t + 1, n))
    loss = values.pow(2).mean() - torch.log_softmax(scores, -1)[..., 0].mean()
    loss.backward()
    grad = torch.cat([p.grad.reshape(-1) for p in model.parameters()]).numpy()
    np.save(path, grad.astype(np.float32))
    return int(grad.size)


def sender(address: str, index: int, grad_path: str, wire_dtype: str, until: float,
           counts: mp.Array) -> None:
    """A synthetic A3C worker: hello, then the same gradient at its last version, forever."""
    import numpy as np

    from a3c.nn.models import configure_torch
    from a3c.wire.protocol import GRADIENTS, HELLO, PARAMS, STOP, WELCOME, Message, Stats
    from workers.client import LearnerClient
    from workers.shards import ShardLinks

    configure_torch()
    grad = np.load(grad_path)
    client = LearnerClient(address, f"synthetic-{index}", request_timeout=10, max_backoff=1,
                           max_bytes=256 << 20, log=lambda text: None)
    reply = None
    while reply is None or reply.kind != WELCOME:
        reply = client.request(Message(HELLO, body={"host": "bench", "pid": os.getpid(),
                                                    "index": index, "signature": ""}))
        if time.monotonic() > until:
            return
        if reply is not None and reply.kind != WELCOME:
            time.sleep(0.2)  # the shards are joining
    client.run_id = reply.run_id
    client.wire_dtype = wire_dtype
    version = reply.version
    link = client
    if "shards" in reply.body:  # a sharded learner: each gradient goes out by slice
        link = ShardLinks(client, reply, np.array(reply.tensors["params"]), 40.0)
        if not link.join(reply.run_id, ""):
            return
    body = Stats(steps=80, episodes=[], sps=0.0, wait_s=0.0, losses={}).to_body()
    while time.monotonic() < until:
        reply = link.wait(link.send(Message(GRADIENTS, version=version, body=body,
                                            tensors={"grad": grad})))
        if reply is None:
            continue
        if reply.kind == STOP:
            break
        if reply.kind == PARAMS:
            version = reply.version
        counts[index] += 1
    client.close()


def read_status(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "status.json").read_text())
    except (OSError, ValueError):
        return {}


def ceiling_once(grad_path: Path, numel: int, wire_dtype: str, senders: int, seconds: float,
                 tmp: Path, apply_batch: str = "auto", device: str = "cpu",
                 shards: int = 1, warm: float = 5.0) -> dict:
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    run_dir = tmp / f"ceiling-{wire_dtype}-{apply_batch}-{shards}"
    learner = subprocess.Popen(
        [sys.executable, "-m", "a3c.app.cli", "learner", "--env", PONG, "--algo", "a3c",
         "--bind", address, "--run-dir", str(run_dir), "--wire-dtype", wire_dtype,
         "--target-return", "none", "--total-steps", str(10 ** 12), "--eval-episodes", "0",
         "--checkpoint-every", "3600", "--time-limit", str(seconds + 60),
         "--apply-batch", apply_batch, "--device", device, "--learner-shards", str(shards)],
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, cwd=ROOT)
    helpers = [subprocess.Popen([sys.executable, "-m", "a3c.app.cli", "shard", "--connect",
                                 address, "--index", str(i)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, cwd=ROOT)
               for i in range(1, shards)]
    learners = [learner, *helpers]
    ctx = mp.get_context("spawn")
    counts = ctx.Array("l", senders)
    until = time.monotonic() + 30 + warm + seconds
    procs = [ctx.Process(target=sender, args=(address, i, str(grad_path), wire_dtype, until,
                                             counts)) for i in range(senders)]
    try:
        for p in procs:
            p.start()
        deadline = time.monotonic() + 60
        while read_status(run_dir).get("updates", 0) < 10:
            if time.monotonic() > deadline or learner.poll() is not None:
                raise RuntimeError("the learner took no gradients")
            time.sleep(0.2)
        time.sleep(warm)
        s0, t0 = read_status(run_dir), time.monotonic()
        cpu0 = [process_cpu_s(p.pid) for p in learners]
        time.sleep(seconds)
        s1, t1 = read_status(run_dir), time.monotonic()
        cpu1 = [process_cpu_s(p.pid) for p in learners]
    finally:
        learner.send_signal(signal.SIGTERM)
        for p in learners:
            try:
                p.wait(60)
            except subprocess.TimeoutExpired:
                p.kill()
        for p in procs:
            p.join(30)
            if p.is_alive():
                p.kill()
    # status.json is written about twice a second: rate over its own wall-clock stamps
    dt = float(s1.get("wall_s", t1)) - float(s0.get("wall_s", t0)) or (t1 - t0)
    grads = s1.get("applied", s1["updates"]) - s0.get("applied", s0["updates"])
    steps = s1["updates"] - s0["updates"]
    applied = grads / dt
    width = 4 if wire_dtype == "float32" else 2
    per_grad = numel * width * 2  # the gradient in, the parameters back
    used = [b - a for a, b in zip(cpu0, cpu1, strict=True)]
    return {"learner_device": device, "wire_dtype": wire_dtype, "apply_batch": apply_batch,
            "senders": senders, "shards": shards,
            "grads_per_s": applied, "gradients_per_s": applied, "steps_per_s": steps / dt,
            "learner_cpu_ms_per_gradient": 1000 * max(used) / grads if grads else None,
            "cpu_ms_per_gradient_by_shard": [round(1000 * u / grads, 3) if grads else None
                                             for u in used],
            "mb_per_s": applied * per_grad / 1e6, "dropped": s1.get("dropped_stale", 0)}


def process_cpu_s(pid: int) -> float:
    """User and system CPU seconds of a process so far (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def worker_rate(seconds: float, tmp: Path) -> float:
    """Gradients per second of one real A3C Pong worker (the preset's), launched alone."""
    r = launch(tmp / "pong-worker", "--env", PONG, "--workers", "1", "--seed", "1",
               "--bind", "tcp://127.0.0.1:*", "--time-limit", str(seconds),
               "--target-return", "none", "--eval-episodes", "0", timeout=seconds + 300)
    return r.summary["updates"] / r.summary["wall_s"]


def ceiling(args: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        grad_path = tmp / "pong-grad.npy"
        numel = pong_gradient(grad_path)
        said = sys.stderr if args.json else sys.stdout  # --json: stdout holds JSON lines only
        print(f"Pong CNN-LSTM: {numel:,} parameters, {numel * 4 / 1e6:.1f} MB at float32",
              file=said)
        rate = worker_rate(args.worker_seconds, tmp) if args.worker_seconds else args.worker_rate
        src = "measured here" if args.worker_seconds else "given"
        print(f"one real Pong worker: {rate:.1f} gradients/s ({src})", flush=True, file=said)
        rows = []
        for shards in (int(k) for k in args.shards.split(",")):
            for dtype in args.dtypes.split(","):
                for batch in args.apply_batch.split(","):
                    rows.append(ceiling_once(grad_path, numel, dtype, args.senders,
                                             args.seconds, tmp, batch, args.device, shards,
                                             args.warm))
                    print(json.dumps(rows[-1]), flush=True)
    if args.json:
        return
    print(f"\n{args.senders} synthetic senders, {args.seconds:.0f} s each; target: 150 "
          "gradients/s on one learner")
    print(f"{'shards':>6} {'wire':>9} {'batch':>5} {'grads/s':>8} {'steps/s':>8} "
          f"{'cpu ms/grad':>11} {'MB/s':>7} {'Pong workers served':>20} {'vs batch 1':>10} "
          f"{'cpu vs 1 shard':>14}")
    base = {(r["shards"], r["wire_dtype"]): r["grads_per_s"] for r in rows
            if r["apply_batch"] == "1"}
    one = {(r["wire_dtype"], r["apply_batch"]): r["learner_cpu_ms_per_gradient"]
           for r in rows if r["shards"] == 1}
    for r in rows:
        served = r["grads_per_s"] / rate if rate else float("nan")
        b = base.get((r["shards"], r["wire_dtype"]))
        ratio = r["grads_per_s"] / b if b else None
        cpu = r["learner_cpu_ms_per_gradient"]
        c1 = one.get((r["wire_dtype"], r["apply_batch"]))
        vs = cpu / c1 if cpu and c1 else None
        print(f"{r['shards']:>6} {r['wire_dtype']:>9} {r['apply_batch']:>5} "
              f"{r['grads_per_s']:>8.1f} {r['steps_per_s']:>8.1f} "
              f"{cpu if cpu is None else round(cpu, 2)!s:>11} "
              f"{r['mb_per_s']:>7.0f} {served:>20.0f} "
              f"{'' if ratio is None else f'{ratio:.2f}x':>10} "
              f"{'' if vs is None else f'{vs:.2f}x':>14}")


def learners_once(k: int, env: str, seconds: float, workers: int, tmp: Path,
                  algo: str = "ppo") -> dict:
    """One ``--learners k`` run of ``algo`` for ``seconds`` (after a warm-up): updates/s and
    each learner process's CPU ms per update."""
    address = f"tcp://127.0.0.1:{free_port()}"
    rendezvous = f"tcp://127.0.0.1:{free_port()}"
    run_dir = tmp / f"learners-{algo}-{k}"
    cli = [sys.executable, "-m", "a3c.app.cli"]
    head = subprocess.Popen(
        [*cli, "learner", "--env", env, "--algo", algo, "--no-preset", "--bind", address,
         "--run-dir", str(run_dir), "--target-return", "none", "--total-steps", str(10 ** 12),
         "--eval-episodes", "0", "--checkpoint-every", "3600", "--time-limit",
         str(seconds + 90), "--learners", str(k), "--learners-bind", rendezvous,
         "--expect-workers", str(workers)],
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, cwd=ROOT)
    ranks = [subprocess.Popen([*cli, "rank", "--connect", rendezvous, "--rank", str(r)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, cwd=ROOT)
             for r in range(1, k)]
    crew = subprocess.Popen([*cli, "worker", "--connect", address, "--workers", str(workers)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, cwd=ROOT)
    learners = [head, *ranks]
    try:
        deadline = time.monotonic() + 120
        while read_status(run_dir).get("updates", 0) < 2:
            if time.monotonic() > deadline or head.poll() is not None:
                raise RuntimeError("the learner took no updates")
            time.sleep(0.2)
        time.sleep(3.0)
        s0, cpu0 = read_status(run_dir), [process_cpu_s(p.pid) for p in learners]
        time.sleep(seconds)
        s1, cpu1 = read_status(run_dir), [process_cpu_s(p.pid) for p in learners]
    finally:
        head.send_signal(signal.SIGTERM)
        for p in [head, *ranks, crew]:
            try:
                p.wait(60)
            except subprocess.TimeoutExpired:
                p.kill()
    dt = float(s1["wall_s"]) - float(s0["wall_s"])
    updates = s1["updates"] - s0["updates"]
    used = [b - a for a, b in zip(cpu0, cpu1, strict=True)]
    return {"algo": algo, "env": env, "learners": k, "workers": workers,
            "updates_per_s": updates / dt if dt else None,
            "env_steps_per_s": (s1["env_steps"] - s0["env_steps"]) / dt if dt else None,
            "learner_cpu_ms_per_update": 1000 * max(used) / updates if updates else None,
            "cpu_ms_per_update_by_rank": [round(1000 * u / updates, 1) if updates else None
                                          for u in used]}


def learners(args: argparse.Namespace) -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp_name:
        for k in (int(x) for x in args.learners.split(",")):
            rows.append(learners_once(k, args.env, args.seconds, args.workers, Path(tmp_name),
                                      args.algo))
            print(json.dumps(rows[-1]), flush=True)
    if args.json:
        return
    base = next((r["learner_cpu_ms_per_update"] for r in rows if r["learners"] == 1), None)
    print(f"\n{args.algo} on {args.env}, defaults, {args.workers} workers, {args.seconds:.0f} s "
          "each")
    print(f"{'learners':>8} {'updates/s':>9} {'env steps/s':>11} {'busiest cpu ms/update':>21} "
          f"{'vs 1 learner':>12}")
    for r in rows:
        cpu = r["learner_cpu_ms_per_update"]
        vs = f"{cpu / base:.2f}x" if cpu and base else ""
        print(f"{r['learners']:>8} {r['updates_per_s']:>9.2f} {r['env_steps_per_s']:>11.0f} "
              f"{cpu if cpu is None else round(cpu, 1)!s:>21} {vs:>12}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    sc = sub.add_parser("scaling", help="1, 2, 4 ... N workers")
    sc.add_argument("--env", default="CartPole-v1")
    sc.add_argument("--max-workers", type=int, default=0)
    sc.add_argument("--seeds", default="1")
    sc.add_argument("--minutes", type=float, default=0.0,
                    help="time-limited runs (for Pong) instead of runs to the target")
    sc.add_argument("--workers", default="",
                    help="worker counts, e.g. 1,4,8,15 (default: 1, 2, 4 ... --max-workers)")
    ce = sub.add_parser("ceiling", help="gradients/s one learner applies")
    ce.add_argument("--senders", type=int, default=3)
    ce.add_argument("--seconds", type=float, default=20.0)
    ce.add_argument("--warm", type=float, default=5.0,
                    help="seconds each cell runs after the learner's 10th update, before it "
                         "is measured (default: 5)")
    ce.add_argument("--dtypes", default="float32,float16,bfloat16")
    ce.add_argument("--apply-batch", default="1,auto",
                    help="the learner's --apply-batch values to compare (default: 1,auto)")
    ce.add_argument("--shards", default="1",
                    help="learner shards to compare, e.g. 1,2 (--learner-shards)")
    ce.add_argument("--worker-seconds", type=float, default=60.0)
    ce.add_argument("--worker-rate", type=float, default=3.0,
                    help="gradients/s of one Pong worker when --worker-seconds is 0")
    le = sub.add_parser("learners", help="data-parallel learners: CPU per update")
    le.add_argument("--learners", default="1,2")
    le.add_argument("--algo", default="ppo", choices=("ppo", "impala"))
    le.add_argument("--env", default="CartPole-v1")
    le.add_argument("--workers", type=int, default=2)
    le.add_argument("--seconds", type=float, default=20.0)
    for p in (sc, ce, le):
        p.add_argument("--device", default="cpu", help="the learner's --device (cpu, cuda)")
        p.add_argument("--json", action="store_true",
                       help="only the JSON lines, one a configuration (no table)")
    args = ap.parse_args()
    {"scaling": scaling, "ceiling": ceiling, "learners": learners}[args.what](args)


if __name__ == "__main__":
    main()
