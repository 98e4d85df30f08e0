#!/usr/bin/env python
"""Chaos: runs to a target while faults are injected at random, for --minutes.

    python scripts/chaos.py [--minutes 10] [--env CartPole-v1] [--workers 2] [--seed 1]

Real processes on this host: a learner, --workers standalone workers reaching it through
scripts/tcp_proxy.py, and the faults, one at a time, each once the run is healthy again after
the last:

    worker_kill   SIGKILL a worker (restarted after 0.5 s, as launch restarts them)
    worker_stop   SIGSTOP a worker for 2-6 s, then SIGCONT
    learner_kill  SIGKILL the learner, then `a3c learner --resume` at once
    proxy_cut     every worker connection reset (a broken link)
    proxy_delay   300 ms more on every chunk for 3 s (a slow link)
    disk_full     the run folder's filesystem (a tmpfs mounted here, when mounting works)
                  full for 3 s
    hostile       a client on the learner's port with forged counts and garbage

Healthy means: the learner alive, all workers live in its status.json and its updates
advancing. A run that reaches its target ends a round and a new run starts, until --minutes
pass. Printed: faults injected by kind; time to recover (median, max, by kind); updates lost
per learner kill against what --checkpoint-every allows; rounds that reached the target; and
whether each round's counters stayed monotonic (metrics.csv and episodes.csv env steps, the
checkpoint index) and no forged count was booked. Exit 0 when every round passed.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import random
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import zmq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from a3c.wire import protocol as P  # noqa: E402
from a3c.wire.protocol import Message, Stats, decode, encode  # noqa: E402
from a3c.wire.transport import routing_id  # noqa: E402

PY = [sys.executable, "-m", "a3c.app.cli"]
KINDS = ("worker_kill", "worker_stop", "learner_kill", "proxy_cut", "proxy_delay", "disk_full",
         "hostile")
RECOVERY_LIMIT_S = 30.0
ROUND_LIMIT_S = 240.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


class Chaos:
    def __init__(self, a: argparse.Namespace):
        self.a = a
        self.rng = random.Random(a.seed)
        self.work = Path(tempfile.mkdtemp(prefix="chaos-"))
        self.logs = self.work / "logs"
        self.logs.mkdir()
        self.disk = self.work / "disk"
        self.disk.mkdir()
        self.tmpfs = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256m", "tmpfs",
                                     str(self.disk)], capture_output=True).returncode == 0
        self.kinds = [k for k in KINDS if k != "disk_full" or self.tmpfs]
        self.lport, self.pport = free_port(), free_port()
        self.proxy = subprocess.Popen(
            [sys.executable, str(ROOT / "scripts" / "tcp_proxy.py"), "--listen",
             f"127.0.0.1:{self.pport}", "--target", f"127.0.0.1:{self.lport}"],
            stdout=open(self.logs / "proxy.log", "w"), stderr=subprocess.STDOUT)
        self.workers: list[subprocess.Popen | None] = [None] * a.workers
        self.learner: subprocess.Popen | None = None
        self.run_dir = self.disk / "run-0"
        self.faults: Counter[str] = Counter()
        self.recovery: dict[str, list[float]] = defaultdict(list)
        self.unrecovered: Counter[str] = Counter()
        self.lost: list[int] = []
        self.rates: list[float] = []  # updates/s seen before each learner kill
        self.after_disk: list[bool] = []  # the kill came soon after a full-disk window
        self.disk_freed = -1e9
        self.rounds: list[dict] = []
        self.forged = 0
        self.booked = False  # a forged count moved the learner's counters

    # processes ----------------------------------------------------------------------------
    def start_worker(self, i: int) -> None:
        log = open(self.logs / f"worker-{i}.log", "a")
        self.workers[i] = subprocess.Popen(
            [*PY, "worker", "--connect", f"tcp://127.0.0.1:{self.pport}", "--name",
             f"chaos-{i}", "--give-up-after", "0", "--request-timeout", "2"],
            stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)

    def start_learner(self, resume: bool) -> None:
        where = (["--resume", str(self.run_dir)] if resume else
                 ["--run-dir", str(self.run_dir), "--env", self.a.env, "--seed",
                  str(self.a.seed + len(self.rounds)), "--target-return",
                  str(self.a.target), "--total-steps", "1000000000", "--eval-episodes", "0",
                  "--checkpoint-every", str(self.a.checkpoint_every),
                  "--checkpoint-retries", "20", "--heartbeat-timeout", "10",
                  *self.a.learner_args.split()])
        log = open(self.logs / f"learner-{len(self.rounds)}.log", "a")
        self.learner = subprocess.Popen(
            [*PY, "learner", "--bind", f"tcp://127.0.0.1:{self.lport}", *where],
            stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)

    def revive(self) -> None:
        """Start again every worker that exited (told to stop at a round's end, or killed)."""
        for i, w in enumerate(self.workers):
            if w is None or w.poll() is not None:
                self.start_worker(i)

    def status(self) -> dict:
        return read_json(self.run_dir / "status.json")

    def healthy(self, baseline: int) -> bool:
        """Learner alive and serving, every worker live, updates past ``baseline``."""
        if self.learner is None or self.learner.poll() is not None:
            return False
        s = self.status()
        try:
            fresh = time.time() - (self.run_dir / "status.json").stat().st_mtime < 2.0
        except OSError:
            fresh = False
        live = [w for w in s.get("workers", []) if w.get("seen_s_ago", 99) < 3.0]
        return (fresh and s.get("pid") == self.learner.pid and s.get("state") == "training"
                and len(live) == self.a.workers
                and s.get("updates", 0) > baseline)

    def wait_healthy(self, kind: str, since: float, baseline: int) -> None:
        while time.monotonic() - since < RECOVERY_LIMIT_S:
            if self.learner is not None and self.learner.poll() is not None:
                return  # the round ended (or the learner failed): judged by the round
            if self.healthy(baseline):
                self.recovery[kind].append(time.monotonic() - since)
                return
            self.revive()
            time.sleep(0.05)
        self.unrecovered[kind] += 1

    # faults -------------------------------------------------------------------------------
    def inject(self, kind: str) -> None:
        self.faults[kind] += 1
        baseline = self.status().get("updates", 0)
        i = self.rng.randrange(self.a.workers)
        w = self.workers[i]
        if kind == "worker_kill" and w is not None:
            w.kill()
            w.wait()
            time.sleep(0.5)
            self.start_worker(i)
        elif kind == "worker_stop" and w is not None:
            w.send_signal(signal.SIGSTOP)
            time.sleep(self.rng.uniform(2.0, 6.0))
            w.send_signal(signal.SIGCONT)
        elif kind == "learner_kill" and self.learner is not None:
            before = self.status()
            self.rates.append(float(before.get("updates_per_s") or 0.0))
            self.learner.kill()
            self.learner.wait()
            index = read_json(self.run_dir / "checkpoints" / "index.json").get("checkpoints")
            saved = index[-1]["updates"] if index else 0
            self.lost.append(max(0, before.get("updates", 0) - saved))
            # checkpoints that fell due while the disk was full are written only after it:
            # a kill soon after loses that window too
            self.after_disk.append(time.monotonic() - self.disk_freed
                                   < 2 * self.a.checkpoint_every)
            baseline = saved
            self.start_learner(resume=True)
        elif kind == "proxy_cut":
            self.proxy.send_signal(signal.SIGUSR1)
        elif kind == "proxy_delay":
            self.proxy.send_signal(signal.SIGUSR2)
            time.sleep(3.0)
            self.proxy.send_signal(signal.SIGUSR2)
        elif kind == "disk_full":
            filler = self.disk / "filler"
            try:
                with open(filler, "ab") as f:
                    while True:
                        f.write(b"\0" * (1 << 20))
                        f.flush()
            except OSError as e:
                assert e.errno == errno.ENOSPC, e
            time.sleep(3.0)
            filler.unlink()
            self.disk_freed = time.monotonic()
        elif kind == "hostile":
            self.hostile()
        self.wait_healthy(kind, time.monotonic(), baseline)

    def hostile(self) -> None:
        """A client on the learner's own port: it says hello under a live worker's name (to be
        refused), then under its own, and sends well-formed gradients with forged counts and
        some garbage. None of its counts may be booked."""
        steps0 = self.status().get("env_steps", 0)
        ctx = zmq.Context()
        socks = []
        try:
            for name in (f"chaos-{self.rng.randrange(self.a.workers)}", "intruder"):
                sock = ctx.socket(zmq.DEALER)
                sock.setsockopt(zmq.LINGER, 0)
                sock.setsockopt(zmq.IDENTITY, routing_id(name))
                sock.connect(f"tcp://127.0.0.1:{self.lport}")
                socks.append(sock)
                sock.send_multipart(encode(Message(P.HELLO, seq=1, body={
                    "host": "chaos", "pid": 1, "signature": ""})))
            welcome = None
            for sock in socks:
                if sock.poll(3000):
                    reply = decode(sock.recv_multipart())
                    if reply.kind == P.WELCOME:
                        welcome = (sock, reply)
            if welcome is None:
                return
            sock, reply = welcome
            n = reply.tensors["params"].size
            forged = [Stats(steps=1 << 40), Stats(steps=4, episodes=[(1e300, 4)]),
                      Stats(steps=4, episodes=[(500.0, 500)] * 9)]
            for seq, stats in enumerate(forged, 2):
                sock.send_multipart(encode(Message(
                    P.GRADIENTS, run_id=reply.run_id, seq=seq, worker_id="intruder",
                    tensors={"grad": np.zeros(n, np.float32)}, body=stats.to_body())))
            sock.send_multipart([b"\x93garbage", b"\x00" * 64])
            self.forged += len(forged)
            time.sleep(0.5)
        finally:
            for sock in socks:
                sock.close(0)
            ctx.term()
        if self.status().get("env_steps", 0) - steps0 > 1 << 30:
            self.booked = True

    # rounds -------------------------------------------------------------------------------
    def end_round(self, t0: float) -> None:
        code = self.learner.wait() if self.learner is not None else None
        summary = read_json(self.run_dir / "summary.json")
        self.rounds.append({"solved": bool(summary.get("solved")), "code": code,
                            "seconds": time.monotonic() - t0,
                            "monotonic": monotonic(self.run_dir),
                            "env_steps": summary.get("env_steps")})

    def run(self) -> int:
        for i in range(self.a.workers):
            self.start_worker(i)
        end = time.monotonic() + self.a.minutes * 60
        try:
            while time.monotonic() < end:
                self.run_dir = self.disk / f"run-{len(self.rounds)}"
                self.revive()
                t0 = time.monotonic()
                self.start_learner(resume=False)
                self.wait_healthy("start", t0, 0)
                while (self.learner is not None and self.learner.poll() is None
                       and time.monotonic() - t0 < ROUND_LIMIT_S and time.monotonic() < end):
                    time.sleep(self.rng.uniform(0.2, 1.0))
                    if self.learner.poll() is None:
                        self.inject(self.rng.choice(self.kinds))
                if self.learner is not None and self.learner.poll() is None:
                    deadline = time.monotonic() + 120  # no more faults: let it finish
                    while self.learner.poll() is None and time.monotonic() < deadline:
                        time.sleep(0.2)
                    if self.learner.poll() is None:
                        self.learner.send_signal(signal.SIGTERM)
                self.end_round(t0)
                shutil.rmtree(self.run_dir, ignore_errors=True)  # keep the tmpfs roomy
        finally:
            self.cleanup()
        return self.report()

    def cleanup(self) -> None:
        for p in [self.learner, *self.workers, self.proxy]:
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.kill()
                p.wait()
        if self.tmpfs:
            subprocess.run(["umount", "-l", str(self.disk)], capture_output=True)

    def report(self) -> int:
        a = self.a
        print(f"chaos: {a.minutes:g} min, {a.env} a3c, {a.workers} workers through a proxy, "
              f"checkpoint every {a.checkpoint_every:g} s"
              + ("" if self.tmpfs else " (no tmpfs here: no disk_full faults)"))
        injected = sum(self.faults.values())
        print(f"faults injected: {injected} ("
              + ", ".join(f"{k} {self.faults[k]}" for k in self.kinds) + ")")
        times = [t for k, ts in self.recovery.items() if k != "start" for t in ts]
        if times:
            print(f"time to recover (from the end of each fault to all workers live and "
                  f"updates advancing): median {statistics.median(times):.2f} s, max "
                  f"{max(times):.2f} s; not within {RECOVERY_LIMIT_S:g} s: "
                  f"{sum(self.unrecovered.values())}")
        for k in self.kinds:
            ts = self.recovery.get(k)
            if ts:
                print(f"  {k:13s} median {statistics.median(ts):5.2f} s  max {max(ts):5.2f} s"
                      f"  ({len(ts)})")
        if self.lost:
            rate = statistics.median([r for r in self.rates if r] or [0.0])
            print(f"updates lost per learner kill: median {statistics.median(self.lost):.0f}, "
                  f"max {max(self.lost)} (--checkpoint-every {a.checkpoint_every:g} s at "
                  f"~{rate:.0f} updates/s allows up to ~{rate * a.checkpoint_every:.0f}, plus "
                  "the status file's lag)")
            plain = [n for n, d in zip(self.lost, self.after_disk, strict=True) if not d]
            soon = [n for n, d in zip(self.lost, self.after_disk, strict=True) if d]
            if plain:
                print(f"  {len(plain)} kills with the disk writable: median "
                      f"{statistics.median(plain):.0f}, max {max(plain)}")
            if soon:
                print(f"  {len(soon)} kills within {2 * a.checkpoint_every:g} s after a full-disk "
                      f"window (its checkpoints written late): median "
                      f"{statistics.median(soon):.0f}, max {max(soon)}")
        solved = sum(r["solved"] for r in self.rounds)
        mono = sum(r["monotonic"] for r in self.rounds)
        print(f"rounds: {solved} of {len(self.rounds)} reached the target ({a.target:g}); "
              f"counters monotonic in {mono} of {len(self.rounds)}; {self.forged} forged "
              f"counts sent, {'SOME BOOKED' if self.booked else 'none booked'}")
        for i, r in enumerate(self.rounds):
            print(f"  round {i}: {'solved' if r['solved'] else 'NOT solved'} in "
                  f"{r['seconds']:.1f} s, exit {r['code']}, {r['env_steps']} env steps, "
                  f"counters {'monotonic' if r['monotonic'] else 'NOT monotonic'}")
        ok = (bool(self.rounds) and solved == len(self.rounds) and mono == len(self.rounds)
              and not self.booked)
        if ok:
            shutil.rmtree(self.work, ignore_errors=True)
        else:
            print(f"logs kept in {self.logs}")
        return 0 if ok else 1


def monotonic(run_dir: Path) -> bool:
    """metrics.csv and episodes.csv env steps never go back; the index's updates rise."""
    for name in ("metrics.csv", "episodes.csv"):
        try:
            rows = (run_dir / name).read_text().splitlines()[1:]
        except OSError:
            return False
        steps = [int(r.split(",")[1]) for r in rows if r.count(",") >= 2]
        if steps != sorted(steps):
            return False
    index = read_json(run_dir / "checkpoints" / "index.json").get("checkpoints") or []
    updates = [e["updates"] for e in index]
    return updates == sorted(updates) and len(set(updates)) == len(updates)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--env", default="CartPole-v1")
    p.add_argument("--target", type=float, default=475.0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--checkpoint-every", type=float, default=2.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--learner-args", default="--lr 3e-4",
                   help="more learner flags (default: a learning rate at which CartPole takes "
                        "about a minute, so that each round meets many faults)")
    return Chaos(p.parse_args()).run()


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
