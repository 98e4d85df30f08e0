"""``launch --backend ray``: the learner and every worker as Ray actors, ZeroMQ still the wire.

Ray places the processes; it carries none of the training traffic. The driver (this process):

1. joins the cluster (``--ray-address``; none starts Ray on this machine) and reserves a
   placement group of one CPU bundle for the learner and one per worker, laid out by
   ``--ray-strategy`` (SPREAD: across nodes where it can);
2. makes CURVE keys for the run, and gives each actor only what it needs as bytes (no shared
   file system is assumed): the learner its pair and the allowlist, each worker its own pair
   and the learner's public key;
3. starts the learner actor, which binds every interface of its node with those keys (a port
   of its own choosing) and runs ``a3c learner`` with the resolved config, its run folder on
   that node;
4. starts the worker actors, each running ``a3c worker --connect tcp://LEARNER_NODE:PORT``.
   A worker actor that dies (its process killed, its node lost) is restarted by Ray
   (``max_restarts=-1``) and its task run again (``max_task_retries=-1``): the new process
   says hello again, as a restarted worker does under ``launch``;
5. prints the learner's status every few seconds, and its summary at the end. Ctrl-C asks the
   learner to stop (final checkpoint), as under ``launch``.

Every actor runs its process as a child with the parent-death signal set, so an actor killed
by Ray takes its process with it.
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from a3c.app.launcher import summary_text
from a3c.app.zygote import parent_death_signal
from a3c.config.resolve import Resolved
from a3c.config.schema import LearnerOptions
from a3c.errors import UserError
from a3c.runs.folder import RunDir, default_run_dir
from a3c.runs.status import plain_line
from a3c.wire import keys as curve
from envs import check_spec

STATUS_EVERY_S = 2.0
READY_TIMEOUT_S = 120.0


def _child(argv: list[str], **kw: Any) -> subprocess.Popen[bytes]:

    return subprocess.Popen(argv, preexec_fn=parent_death_signal, **kw)


def _write_keys(files: dict[str, bytes]) -> str:
    """The key files an actor was given, in a private folder of its node; the folder."""
    root = Path(tempfile.mkdtemp(prefix="a3c-keys-"))  # 0700
    for rel, data in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
    return str(root)


def _node() -> dict[str, str]:
    import ray  # an optional extra: pip install 'a3c-zmq[ray]'

    return {"node_id": ray.get_runtime_context().get_node_id(),
            "ip": ray.util.get_node_ip_address(), "host": socket.gethostname()}


class LearnerActor:
    """Runs ``a3c learner`` on its node; reports its address, status and summary."""

    def __init__(self, config_yaml: str, run_dir: str, keys: dict[str, bytes]):
        self.config_yaml, self.run_dir = config_yaml, Path(run_dir)
        self.keys = _write_keys(keys)
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> dict[str, str]:
        with socket.socket() as s:  # a free port of this node (bound by the learner at once)
            s.bind(("", 0))
            port = s.getsockname()[1]
        (self.run_dir / "logs").mkdir(parents=True, exist_ok=True)
        log = open(self.run_dir / "logs" / "learner.log", "ab")
        self.proc = _child([sys.executable, "-m", "a3c.app.cli", "learner", "--config", "-",
                            "--no-preset", "--bind", f"tcp://0.0.0.0:{port}", "--keys",
                            self.keys, "--run-dir", str(self.run_dir)],
                           stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT)
        assert self.proc.stdin is not None
        self.proc.stdin.write(self.config_yaml.encode())
        self.proc.stdin.close()
        node = _node()
        return {**node, "address": f"tcp://{node['ip']}:{port}", "log": log.name}

    def status(self) -> dict[str, Any]:
        try:
            return dict(json.loads((self.run_dir / "status.json").read_text()))
        except (OSError, ValueError):
            return {}

    def poll(self) -> int | None:
        assert self.proc is not None
        return self.proc.poll()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)

    def finish(self) -> dict[str, Any]:
        """Wait for the learner; its exit code, summary (if written) and the log's tail."""
        assert self.proc is not None
        code = self.proc.wait()
        try:
            summary = json.loads((self.run_dir / "summary.json").read_text())
        except (OSError, ValueError):
            summary = None
        log = self.run_dir / "logs" / "learner.log"
        tail = log.read_text(errors="replace").splitlines()[-15:] if log.exists() else []
        return {"code": code, "summary": summary, "tail": tail}


class WorkerActor:
    """Runs one ``a3c worker`` on its node until the learner stops it."""

    def __init__(self, index: int, keys: dict[str, bytes]):
        self.index = index
        self.keys = _write_keys(keys)

    def node(self) -> dict[str, str]:
        return _node()

    def run(self, address: str, name: str) -> int:
        proc = _child([sys.executable, "-m", "a3c.app.cli", "worker", "--connect", address,
                       "--keys", self.keys, "--key-name", f"worker-{self.index}",
                       "--index", str(self.index), "--name", name])
        return proc.wait()


class ShardActor:
    """Runs one ``a3c shard`` (--learner-shards) on its node until its head stops it: it
    binds every interface of its node (a port of its own choosing) with the learner's keys
    and joins the head with a key pair of its own."""

    def __init__(self, index: int, keys: dict[str, bytes], key_name: str):
        self.index, self.key_name = index, key_name
        self.keys = _write_keys(keys)

    def node(self) -> dict[str, str]:
        return _node()

    def run(self, address: str) -> int:
        proc = _child([sys.executable, "-m", "a3c.app.cli", "shard", "--connect", address,
                       "--index", str(self.index), "--bind", "tcp://0.0.0.0:*", "--keys",
                       self.keys, "--key-name", self.key_name])
        return proc.wait()


def _key_files(folder: Path, workers: int) -> tuple[dict[str, bytes], list[dict[str, bytes]]]:
    """What the learner gets (its pair, the allowlist) and what each worker gets (its pair,
    the learner's public key), read from a keys folder of ``workers`` pairs (a learner
    shard's pair is one of them: see ``_shard_keys``)."""
    def read(rel: str) -> bytes:
        return (folder / rel).read_bytes()

    learner = {"learner.key": read("learner.key"),
               "learner.key_secret": read("learner.key_secret"),
               **{f"allowed/worker-{i}.key": read(f"allowed/worker-{i}.key")
                  for i in range(workers)}}
    each = [{"learner.key": read("learner.key"),
             f"workers/worker-{i}.key": read(f"workers/worker-{i}.key"),
             f"workers/worker-{i}.key_secret": read(f"workers/worker-{i}.key_secret")}
            for i in range(workers)]
    return learner, each


def _shard_keys(learner: dict[str, bytes], pair: dict[str, bytes]) -> dict[str, bytes]:
    """A shard serves the workers as the learner does (its pair and the allowlist) and joins
    the head with a pair of its own."""
    return {**learner, **pair}


def _check_reachable(address: str) -> None:
    """A host:port head that nothing answers on is one line now (Ray itself retries its GCS
    for minutes); 'auto', ray:// and the empty address are left to Ray."""
    if not address or address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise UserError(f"--ray-address {address!r}: expected host:port, auto or ray://host:port")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as e:
        raise UserError(f"--ray-address {address}: no Ray head answers there "
                        f"({e.strerror or e}); start one with `ray start --head`") from None


def launch_ray(resolved: Resolved) -> int:
    """Run ``launch --backend ray`` to its end; the exit code."""
    try:

        # Ray's own annotations do not follow actor handles through .options(): Any here
        ray: Any = importlib.import_module("ray")
        placement_group: Any = importlib.import_module("ray.util.placement_group")
        strategies: Any = importlib.import_module("ray.util.scheduling_strategies")
    except ImportError:
        raise UserError("--backend ray needs Ray: pip install 'a3c-zmq[ray]'") from None

    cfg, lopts, opts = resolved.cfg, resolved.learner, resolved.launch
    check_spec(cfg.env)
    run_dir = Path(lopts.run_dir or default_run_dir(cfg.env, cfg.algo)).resolve()
    if RunDir(run_dir).holds_run() and not lopts.resume:  # seen from here, where it is shared
        raise UserError(f"{run_dir} already holds a run; pass a new --run-dir "
                        f"(or --resume {run_dir} to continue it)")
    workers = opts.workers
    if lopts.learners > 1:
        raise UserError("--backend ray does not place data-parallel learners (--learners) yet: "
                        "use the local launch, scripts/launch_ssh.sh --learners or "
                        "LEARNERS= with scripts/slurm.sbatch")
    # the learner's own options come from its actor (bind, keys, run folder); the rest as given
    config = Resolved(cfg, LearnerOptions(**{
        **{k: getattr(lopts, k) for k in ("resume", "max_message_mb", "max_workers", "wandb",
                                         "device", "learner_shards")},
        "expect_workers": lopts.expect_workers or workers})).yaml()
    _check_reachable(opts.ray_address)
    try:
        ray.init(address=opts.ray_address or None, logging_level=logging.ERROR,
                 log_to_driver=False, include_dashboard=False)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise UserError(f"--ray-address {opts.ray_address or '(local)'}: {e}") from None
    shards = lopts.learner_shards - 1  # beside the head, each an actor of its own
    bundles = workers + 1 + shards
    pg = placement_group.placement_group([{"CPU": 1}] * bundles, strategy=opts.ray_strategy)
    try:
        ready, _ = ray.wait([pg.ready()], timeout=READY_TIMEOUT_S)
        if not ready:
            free = ray.available_resources().get("CPU", 0)
            extra = f", {shards} learner shards" if shards else ""
            raise UserError(f"the Ray cluster cannot place {bundles} one-CPU actors "
                            f"(the learner{extra} and --workers {workers}) with "
                            f"{opts.ray_strategy}: {free:g} CPUs free")
        with tempfile.TemporaryDirectory() as tmp:
            curve.generate(tmp, workers + shards)
            learner_keys, pairs = _key_files(Path(tmp), workers + shards)
            worker_keys = pairs[:workers]
            shard_keys = [_shard_keys(learner_keys, pair) for pair in pairs[workers:]]

        def at(i: int) -> Any:
            return strategies.PlacementGroupSchedulingStrategy(
                placement_group=pg, placement_group_bundle_index=i)

        learner = ray.remote(num_cpus=1, max_restarts=0)(LearnerActor).options(
            scheduling_strategy=at(0)).remote(config, str(run_dir), learner_keys)
        try:
            result = _run_actors(ray, learner, worker_keys, at, shard_keys)
        # only the learner's calls raise this: worker actors restart and retry their calls
        except ray.exceptions.RayActorError as e:  # its process or its node died
            print(f"launch: ray: the learner's actor died ({_first_line(e)}); the run's "
                  f"checkpoints are in {run_dir}, and the same command with --resume {run_dir} "
                  "continues it", file=sys.stderr, flush=True)
            return 1
    finally:
        placement_group.remove_placement_group(pg)
        ray.shutdown()
    summary = result["summary"]
    if summary is None:
        print("launch: the learner ended without a summary; its log's end:\n  "
              + "\n  ".join(result["tail"]), file=sys.stderr, flush=True)
        return int(result["code"]) or 1
    print(summary_text(summary), flush=True)
    return int(result["code"])


def _first_line(err: BaseException) -> str:
    """The first line of Ray's message of an error (the rest is its traceback and context)."""
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    return lines[0] if lines else type(err).__name__


def _run_actors(ray: Any, learner: Any, worker_keys: list[dict[str, bytes]],
                at: Any, shard_keys: list[dict[str, bytes]] | None = None) -> dict[str, Any]:
    """Start the learner's process, its shards (--learner-shards), then one worker actor per
    key set; follow the run to its end. Every actor is killed on the way out, whatever the
    way."""

    pool: list[Any] = []
    helpers: list[Any] = []
    try:
        where = ray.get(learner.start.remote())
        print(f"launch: ray: learner on {where['host']} ({where['ip']}), "
              f"node {where['node_id'][:8]}, at {where['address']}; log {where['log']}",
              flush=True)
        first = len(worker_keys) + 1  # the shards' bundles follow the workers'
        shard = ray.remote(num_cpus=1, max_restarts=0)(ShardActor)  # a lost one stops the run
        for i, keys in enumerate(shard_keys or []):
            name = next(k for k in keys if k.startswith("workers/") and
                        k.endswith(".key_secret"))[len("workers/"):-len(".key_secret")]
            helpers.append(shard.options(scheduling_strategy=at(first + i)).remote(
                i + 1, keys, name))
        if helpers:
            shard_nodes = ray.get([h.node.remote() for h in helpers])
            for h in helpers:
                h.run.remote(where["address"])
            print("launch: ray: learner shards on " + ", ".join(
                f"{i + 1}: {n['host']} ({n['ip']}, node {n['node_id'][:8]})"
                for i, n in enumerate(shard_nodes)), flush=True)
        actor = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=-1)(WorkerActor)
        pool += [actor.options(scheduling_strategy=at(i + 1)).remote(i, keys)
                 for i, keys in enumerate(worker_keys)]
        nodes = ray.get([w.node.remote() for w in pool])
        print("launch: ray: workers on " + ", ".join(
            f"{i}: {n['host']} ({n['ip']}, node {n['node_id'][:8]})"
            for i, n in enumerate(nodes)), flush=True)
        used = {where["node_id"], *(n["node_id"] for n in nodes)}
        print(f"launch: ray: {len(used)} node(s) in use", flush=True)
        runs = [w.run.remote(where["address"], f"ray-worker-{i}") for i, w in enumerate(pool)]
        result = _follow(ray, learner, plain_line)
        ray.wait(runs, num_returns=len(runs), timeout=30)
        return result
    finally:
        for w in [*pool, *helpers]:
            ray.kill(w)
        ray.kill(learner)


def _follow(ray: Any, learner: Any, plain_line: Any) -> dict[str, Any]:
    """Print the learner's status until it exits (Ctrl-C: ask it to stop); its result."""
    interrupts = 0
    last = 0.0
    while True:
        try:
            if ray.get(learner.poll.remote()) is not None:
                return dict(ray.get(learner.finish.remote()))
            now = time.monotonic()
            if now - last >= STATUS_EVERY_S:
                status = ray.get(learner.status.remote())
                if status:
                    print(plain_line(status), flush=True)
                last = now
            time.sleep(0.2)
        except KeyboardInterrupt:
            interrupts += 1
            print("\nlaunch: stopping (final checkpoint)", file=sys.stderr, flush=True)
            ray.get(learner.stop.remote())
            if interrupts > 1:
                raise
