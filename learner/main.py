"""The learner process: build the model and rule (or restore them with --resume), bind, serve,
then checkpoint, evaluate and write the run's summary. ``a3c learner`` and ``launch`` both end
up here."""

from __future__ import annotations

import dataclasses
import math
import signal
import statistics
import time
import uuid
from pathlib import Path
from typing import Any

import torch
import yaml
import zmq

from a3c.checkpoint import load_checkpoint, save_checkpoint, set_aside
from a3c.config import LearnerOptions, TrainConfig, is_loopback, target_value
from a3c.errors import UserError
from a3c.evaluate import evaluate
from a3c.keys import server_keys, start_authenticator
from a3c.metrics import MetricsLogger
from a3c.models import build_model, configure_torch, signature_extra
from a3c.params import model_signature
from a3c.runs import RunDir, atomic_write, config_dict, default_run_dir, write_json
from a3c.status import plain_line
from a3c.transport import bind_router
from envs import env_info
from learner.base import Rule
from learner.rules import make_rule
from learner.server import Counters, LearnerServer

EVAL_SEED_OFFSET = 1_000_000
STATUS_LINE_S = 10.0
_T0 = time.monotonic()


def resolve_target(raw: Any, threshold: float | None) -> float | None:
    """The return that stops the run: 'auto' means the env's reward_threshold."""
    value = target_value(raw)
    if value == "auto":
        return threshold
    return value  # type: ignore[return-value]


def log(text: str) -> None:
    print(f"learner [{time.monotonic() - _T0:7.2f}s]: {text}", flush=True)


@dataclasses.dataclass
class Restored:
    """What a resumed run carries over from its checkpoint."""

    run_id: str
    counters: Counters
    recent: list[float]
    checkpoint: Path


def restore(run: RunDir, rule: Rule, signature: str) -> Restored:
    """Load the newest good checkpoint of ``run`` into ``rule``; set damaged ones aside."""
    loaded = load_checkpoint(run.path, log=log)
    if loaded.damaged:
        set_aside(loaded.damaged)
    ckpt = loaded.payload
    if ckpt.get("signature") != signature:
        raise UserError(f"{loaded.path} holds model {ckpt.get('signature')}, but these settings "
                        f"build {signature}: resume with the run's own model settings")
    rule.load_state_dict(ckpt)
    torch.set_rng_state(ckpt["rng"]["torch"])
    log(f"resumed from {loaded.path}: version {rule.version}, "
        f"{ckpt['counters']['env_steps']:,} env steps")
    return Restored(str(ckpt["run_id"]), Counters.from_state(ckpt["counters"]),
                    [float(x) for x in ckpt.get("recent_returns", [])], loaded.path)


def run_learner(cfg: TrainConfig, opts: LearnerOptions) -> int:
    """Serve one run to its end; returns the process exit code."""
    configure_torch()
    torch.manual_seed(cfg.seed)
    if opts.insecure and not opts.keys and not is_loopback(opts.bind):
        log(f"WARNING: {opts.bind} is bound without authentication or encryption")
    info = env_info(cfg.env, cfg.env_kwargs)
    target = resolve_target(cfg.target_return, info.reward_threshold)
    model = build_model(cfg, info.observation_space, info.action_space)
    signature = model_signature(model, signature_extra(cfg, info.observation_space,
                                                       info.action_space))
    rule = make_rule(cfg, model, info.observation_space, info.action_space, info.frame_stack)
    if opts.resume:
        run = RunDir(Path(opts.resume))
        restored: Restored | None = restore(run, rule, signature)
    else:
        run = RunDir(Path(opts.run_dir) if opts.run_dir else default_run_dir(cfg.env, cfg.algo))
        if run.holds_run():
            raise UserError(f"{run.path} already holds a run; pass a new --run-dir "
                            f"(or --resume {run.path} to continue it)")
        restored = None
    keys = server_keys(opts.keys) if opts.keys else None
    max_bytes = int(opts.max_message_mb * (1 << 20))
    ctx = zmq.Context()
    auth = start_authenticator(ctx, keys) if keys is not None else None
    try:
        sock, endpoint = bind_router(ctx, opts.bind, max_bytes=max_bytes, curve=keys)
    except UserError:
        if auth is not None:
            auth.stop()  # type: ignore[attr-defined]
        ctx.term()
        raise
    try:
        resolved = config_dict(cfg, dataclasses.replace(opts, run_dir=str(run.path)))
        if restored is None:
            run.create(resolved)
            run_id, counters = uuid.uuid4().hex[:12], Counters()
        else:
            atomic_write(run.config, yaml.safe_dump(resolved, sort_keys=False).encode())
            run_id, counters = restored.run_id, restored.counters
        return _serve(cfg, opts, run, rule, sock, endpoint, run_id, counters, signature, target,
                      max_bytes, restored)
    finally:
        sock.close(0)
        if auth is not None:
            auth.stop()  # type: ignore[attr-defined]
        ctx.term()


def _serve(cfg: TrainConfig, opts: LearnerOptions, run: RunDir, rule: Rule,
           sock: zmq.Socket, endpoint: str, run_id: str, counters: Counters, signature: str,
           target: float | None, max_bytes: int, restored: Restored | None) -> int:
    t0 = time.monotonic()
    metrics = MetricsLogger(run.path)
    server = LearnerServer(cfg=cfg, sock=sock, rule=rule, run=run, metrics=metrics,
                           run_id=run_id, signature=signature, target=target, endpoint=endpoint,
                           max_bytes=max_bytes, counters=counters, max_workers=opts.max_workers,
                           log=log)
    if restored is not None:
        server.recent.extend(restored.recent)

    def checkpoint() -> Path:
        server.counters.train_wall_s = server.wall_s()
        payload = {"format": 1, "run_id": run_id, "signature": signature,
                   "config": dataclasses.asdict(cfg), **rule.state_dict(),
                   "counters": server.counters.state_dict(),
                   "recent_returns": list(server.recent),
                   "rng": {"torch": torch.get_rng_state()}}
        return save_checkpoint(run.checkpoints, payload, server.counters.updates,
                               cfg.keep_checkpoints)

    server.checkpoint_hook = checkpoint
    _install_signal_handlers(server)
    last_line = [time.monotonic()]

    def periodic_line() -> None:
        if time.monotonic() - last_line[0] >= STATUS_LINE_S:
            last_line[0] = time.monotonic()
            log(plain_line(server.status()))

    server.on_periodic = periodic_line
    reason = server.serve()
    server.state = "stopping"
    server.write_metrics(time.monotonic())
    server.stop_workers()
    ckpt = checkpoint()
    log(f"stopped ({reason}) after {server.counters.env_steps:,} env steps, "
        f"{server.counters.updates:,} updates, {server.counters.train_wall_s:.1f}s; "
        f"checkpoint {ckpt}")
    returns: list[float] = []
    if reason != "interrupted" and cfg.eval_episodes > 0:
        server.state = "evaluating"
        server.write_status()
        rule.model.eval()
        returns = evaluate(rule.model, cfg.env, cfg.eval_episodes,
                           seed=cfg.seed + EVAL_SEED_OFFSET, env_kwargs=cfg.env_kwargs,
                           greedy=cfg.eval_greedy)
        log(f"evaluation over {len(returns)} episodes: {_mean(returns):.2f} "
            f"+/- {_std(returns):.2f}")
    summary = {
        "solved": reason == "target", "stop_reason": reason, "algo": cfg.algo,
        "env": cfg.env, "run_id": run_id, "run_dir": str(run.path),
        "env_steps": server.counters.env_steps, "updates": server.counters.updates,
        "episodes": server.counters.episodes, "wall_s": round(server.counters.train_wall_s, 3),
        "process_wall_s": round(time.monotonic() - t0, 3),
        "target_return": target, "return_window": server.return_window(),
        "eval_return_mean": _mean(returns) if returns else None,
        "eval_return_std": _std(returns) if returns else None,
        "eval_episodes": len(returns),
        "checkpoint": str(ckpt), "tensorboard_logdir": str(run.path),
        "dropped_stale": server.counters.dropped_stale,
        "sync_missed": server.counters.sync_missed,
        "rejected": dict(server.rejected),
        "resumed_from": str(restored.checkpoint) if restored is not None else None,
    }
    write_json(run.summary, summary)
    server.state = "done"
    server.write_status()
    metrics.close()
    server.drain_with_stop(0.2)
    log(f"run folder {run.path}  summary {run.summary}  "
        f"TensorBoard: tensorboard --logdir {run.path}")
    return 0 if reason != "interrupted" else 130


def _install_signal_handlers(server: LearnerServer) -> None:
    """First SIGINT/SIGTERM: stop gracefully (final checkpoint). Second: stop now."""

    def handler(signum: int, frame: Any) -> None:
        if server.stop_reason is None:
            server.request_stop("interrupted")
            log(f"got signal {signum}; stopping after a final checkpoint")
        else:
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def _mean(xs: list[float]) -> float:
    return statistics.fmean(xs) if xs else math.nan


def _std(xs: list[float]) -> float:
    return statistics.pstdev(xs) if len(xs) > 1 else 0.0
