"""The learner process: build the model and rule (or restore them with --resume), bind, serve,
then checkpoint, evaluate and write the run's summary. ``a3c learner`` and ``launch`` both end
up here."""

from __future__ import annotations

import copy
import dataclasses
import json
import signal
import threading
import time
import traceback
from pathlib import Path
from types import FrameType

import torch
import zmq

from a3c.acting.episodes import evaluate_episodes
from a3c.config.algorithms import algorithm, load, shardable
from a3c.config.resolve import Resolved
from a3c.config.schema import LearnerOptions, TrainConfig
from a3c.config.settings import nested, target_value
from a3c.errors import UserError
from a3c.nn.models import configure_torch
from a3c.runs.checkpoint import has_checkpoints
from a3c.runs.folder import RunDir, RunLock, atomic_write, default_run_dir, trim_rows
from a3c.runs.metrics import MetricsLogger, columns, mean_std
from a3c.runs.tracking import WandbTracker
from a3c.wire.keys import server_keys, start_authenticator
from a3c.wire.protocol import Episode, success_rate
from a3c.wire.transport import bind_router, is_loopback
from envs import env_info
from learner.base import Rule, rule_for
from learner.dataparallel import head_group
from learner.evaluation import SHARE_SEED_STRIDE, Share
from learner.run import LearnerRun, Restored, restore
from learner.server import EVAL_SEED_OFFSET, LearnerServer, make_server
from learner.shards import ShardSet
from learner.stoprules import StopRules

_T0 = time.monotonic()
SHARD_GATHER_S = 10.0  # the final checkpoint waits this long for the shards' state


def resolve_target(raw: object, threshold: float | None) -> float | None:
    """The return that stops the run: 'auto' means the env's reward_threshold."""
    value = target_value(raw)
    if value == "auto":
        return threshold
    assert value is None or isinstance(value, float)
    return value


def log(text: str) -> None:
    try:
        print(f"learner [{time.monotonic() - _T0:7.2f}s]: {text}", flush=True)
    except OSError:  # the log's disk is full: the line is lost, the run is not
        pass


def learner_device(name: str, algo: str, host_only: bool) -> torch.device:
    """--device: 'cpu', 'cuda', 'cuda:N' or 'auto' (a GPU when there is one and the rule can
    use it)."""
    text = name.strip().lower()
    if text == "auto":
        text = "cuda" if torch.cuda.is_available() and not host_only else "cpu"
    try:
        device = torch.device(text)
    except RuntimeError:
        raise UserError(f"--device {name!r}: expected cpu, cuda, cuda:N or auto") from None
    if device.type not in ("cpu", "cuda"):
        raise UserError(f"--device {name!r}: expected cpu, cuda, cuda:N or auto")
    if device.type == "cuda":
        if host_only:
            raise UserError(f"--device {name}: {algo}'s table is updated in place on the CPU; "
                            "use --device cpu (or auto)")
        if not torch.cuda.is_available():
            built = f"CUDA {torch.version.cuda}" if torch.version.cuda else "the CPU only"
            raise UserError(f"--device {name}: no CUDA GPU here (this torch "
                            f"{torch.__version__} is built for {built}); use --device cpu "
                            "or auto")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise UserError(f"--device {name}: there are {torch.cuda.device_count()} GPUs "
                            f"(cuda:0 .. cuda:{torch.cuda.device_count() - 1})")
    return device


def run_learner(cfg: TrainConfig, opts: LearnerOptions) -> int:
    """Serve one run to its end; returns the process exit code."""
    global _T0
    _T0 = time.monotonic()  # the log's clock (this module may be imported long before a run)
    configure_torch()
    torch.manual_seed(cfg.seed)
    if opts.insecure and not opts.keys and not is_loopback(opts.bind):
        log(f"WARNING: {opts.bind} is bound without authentication or encryption")
    algo = algorithm(cfg.algo)
    info = env_info(cfg.env, cfg.env_kwargs)
    target = resolve_target(cfg.stop.target_return, info.reward_threshold)
    rule_class: type[Rule] = load(algo.rule)
    device = learner_device(opts.device, cfg.algo, rule_class.host_only)
    rule, signature = rule_for(cfg, info, device)
    shards = None
    if opts.learner_shards > 1:  # this learner owns slice 0 (before a resume loads its state)
        shardable(cfg.algo, cfg, opts.device)
        shards = ShardSet(opts.learner_shards, rule, log)
    if device.type != "cpu":
        log(f"learner device: {device} ({torch.cuda.get_device_name(device)})")
    restored: Restored | None = None
    if opts.resume:
        folder = RunDir(Path(opts.resume))
        if not folder.path.is_dir():
            raise UserError(f"--resume {folder.path}: no such run folder")
        lock = RunLock.acquire(folder.path, log)
        try:
            if has_checkpoints(folder.checkpoints):
                restored = restore(folder, rule, signature, log)
            else:  # killed (or requeued) before its first checkpoint: nothing to lose
                log(f"no checkpoint in {folder.checkpoints} yet: starting the run from the "
                    "beginning in the same folder")
                for rows in (folder.metrics, folder.episodes):
                    trim_rows(rows, -1)
        except BaseException:
            lock.release()
            raise
    else:
        folder = RunDir(Path(opts.run_dir) if opts.run_dir
                        else default_run_dir(cfg.env, cfg.algo))
        if folder.holds_run():
            raise UserError(f"{folder.path} already holds a run; pass a new --run-dir "
                            f"(or --resume {folder.path} to continue it)")
        lock = None  # taken once bound: a busy port leaves no folder behind
    try:
        if opts.learners > 1:  # the ranks join, and are given the head's (restored) state
            rule.group = head_group(opts, cfg, signature, rule, log)
        return _bind_and_serve(cfg, opts, folder, rule, signature, target, restored, lock,
                               shards)
    finally:
        if rule.group is not None:
            rule.group.stop()
            rule.group.close()
        if lock is not None:
            lock.release()


def _bind_and_serve(cfg: TrainConfig, opts: LearnerOptions, folder: RunDir, rule: Rule,
                    signature: str, target: float | None, restored: Restored | None,
                    held: RunLock | None, shards: ShardSet | None = None) -> int:
    keys = server_keys(opts.keys) if opts.keys else None
    max_bytes = int(opts.max_message_mb * (1 << 20))
    ctx = zmq.Context()
    auth = start_authenticator(ctx, keys) if keys is not None else None
    try:
        sock, endpoint = bind_router(ctx, opts.bind, max_bytes=max_bytes, curve=keys)
    except UserError:
        if auth is not None:
            auth.stop()
        ctx.term()
        raise
    lock = held
    try:
        if lock is None:
            lock = RunLock.acquire(folder.path, log)
        resolved = Resolved(cfg, dataclasses.replace(opts, run_dir=str(folder.path)))
        if restored is None and not opts.resume:
            folder.create(resolved.yaml())
        else:
            atomic_write(folder.config, resolved.yaml().encode())
        rule.expect_workers(opts.expect_workers)
        stop = StopRules(cfg.stop, target, restored.recent if restored else ())
        run = LearnerRun(folder, cfg, rule, signature, stop, restored, log=log, lock=lock)
        run.shards = shards
        tracker = WandbTracker(opts.wandb, run_id=run.run_id, name=folder.path.name,
                               config=nested(cfg), folder=folder.path) if opts.wandb else None
        return _serve(run, sock, endpoint, max_bytes, opts.max_workers, tracker)
    finally:
        sock.close(0)
        if auth is not None:
            auth.stop()
        ctx.term()
        if held is None and lock is not None:
            lock.release()


def _serve(run: LearnerRun, sock: zmq.Socket, endpoint: str, max_bytes: int,
           max_workers: int, tracker: WandbTracker | None) -> int:
    t0 = time.monotonic()
    metrics = MetricsLogger(run.folder.path, columns(algorithm(run.cfg.algo)), tracker=tracker,
                            on_error=run.write_failed,
                            purge_step=run.restored.env_steps if run.restored else None)
    threading.excepthook = _thread_failed
    server = make_server(run, sock, endpoint, max_bytes=max_bytes, log=log,
                         max_workers=max_workers, metrics=metrics, status_lines=True)
    try:
        return _serve_run(run, server, tracker, t0)
    finally:
        server.monitor.close()  # before the socket and context close


def _serve_run(run: LearnerRun, server: LearnerServer, tracker: WandbTracker | None,
               t0: float) -> int:
    reporter = server.reporter
    signals = _install_signal_handlers(server)
    reason = server.serve()
    if run.rule.group is not None:  # the ranks are not needed past training
        run.rule.group.stop()
    reporter.state = "stopping"
    reporter.write_metrics(time.monotonic())
    confirmed = server.confirmation if reason == "target" else None
    whole = reason != "shard_lost" and server.gather_shards(SHARD_GATHER_S)
    if not whole:
        reason = server.stop.reason = "shard_lost"
        log("the final checkpoint is not written: a learner shard's slice is missing")
    if confirmed is not None:  # the policy kept and judged is the one the evaluation confirmed
        run.rule.model.load_state_dict(confirmed.state)
    ckpt = run.final_checkpoint() if reason not in ("checkpoint_failed", "shard_lost") \
        else None
    c = run.counters
    newest = ckpt or run.last_good()
    log(f"stopped ({reason}) after {c.env_steps:,} env steps, {c.updates:,} updates, "
        f"{c.train_wall_s:.1f}s; checkpoint {newest or 'none written'}"
        + ("" if ckpt else " (the final one could not be written)"))
    played: list[Episode] = []
    if confirmed is not None:
        played = confirmed.episodes()
        mean, std = mean_std([ep.ret for ep in played])
        log(f"evaluation over {len(played)} episodes (the confirmation at "
            f"{confirmed.env_steps:,} env steps): {mean:.2f} +/- {std:.2f}")
    elif signals.skip_evaluation:
        log("the final evaluation was skipped (a signal while stopping); the summary has none")
    elif reason not in ("interrupted", "checkpoint_failed", "env_error", "rejected",
                        "shard_lost", "learner_lost"):
        try:
            signals.interruptible = True
            played = _final_evaluation(run, server)
        except KeyboardInterrupt:  # a signal while it played: the evaluation, not the summary
            log("the final evaluation was interrupted; the summary has none")
        except Exception as e:  # an env that fails here costs the evaluation, not the summary
            log(f"the final evaluation failed, the summary has none: {type(e).__name__}: {e}\n"
                + traceback.format_exc())
        finally:
            signals.interruptible = False
    returns = [ep.ret for ep in played]
    server.stop_workers()
    cfg, folder = run.cfg, run.folder
    summarized = run.write_summary({
        "solved": reason == "target", "stop_reason": reason, "algo": cfg.algo,
        "env": cfg.env, "run_id": run.run_id, "run_dir": str(folder.path),
        "env_steps": c.env_steps, "updates": c.updates, "applied": c.applied,
        "episodes": c.episodes,
        "wall_s": round(c.train_wall_s, 3), "process_wall_s": round(time.monotonic() - t0, 3),
        "target_return": run.stop.target, "return_window": run.stop.window(),
        "eval_return_mean": mean_std(returns)[0] if returns else None,
        "eval_return_std": mean_std(returns)[1] if returns else None,
        "eval_episodes": len(returns),
        "eval_success_rate": success_rate(played),
        "eval_greedy": cfg.stop.eval_greedy or run.rule.model.greedy_only,
        "target_window": cfg.stop.target_window, "stop_on": cfg.stop.stop_on,
        "confirmations": run.stop.confirmations, "reached_window": run.stop.reached_window,
        "best_eval": run.best,
        "checkpoint": str(newest) if newest else None,
        "final_checkpoint_written": ckpt is not None,
        "tensorboard_logdir": str(folder.path),
        "dropped_stale": c.dropped_stale, "sync_missed": c.sync_missed,
        "rejected": dict(c.rejected), "write_failures": dict(c.write_failures),
        "env_errors": c.env_errors, "env_faults": list(reporter.faults.values()),
        "error": run.fault,
        "resumed_from": str(run.restored.checkpoint) if run.restored is not None else None,
        "learner_shards": run.shards.describe() if run.shards is not None else None,
        "learners": run.rule.group.world if run.rule.group is not None else 1,
    })
    reporter.state = "done"
    reporter.write_status()
    reporter.close()
    if tracker is not None and summarized:
        tracker.finish(json.loads(folder.summary.read_text()))
    server.drain_with_stop(0.2)
    log(f"run folder {folder.path}  summary {folder.summary if summarized else '(not written)'}"
        f"  TensorBoard: tensorboard --logdir {folder.path}")
    if reason == "checkpoint_failed":
        log(f"error: {run.failed_in_a_row} checkpoint writes in a row failed "
            f"({run.last_error}); the run stopped. Newest good checkpoint: "
            f"{newest or 'none'}. Free space in {folder.checkpoints} and --resume {folder.path}")
        return 1
    if reason in ("env_error", "rejected"):
        how = (f"--env-errors {cfg.run.env_errors}" if reason == "env_error"
               else f"--reject-patience {cfg.run.reject_patience:g}")
        log(f"error: {run.fault} ({how}); checkpoint {newest or 'none'}")
        return 1
    if reason == "learner_lost":
        log(f"error: {run.fault}; checkpoint {newest or 'none'}: --resume {folder.path} "
            "continues the run")
        return 1
    if reason == "shard_lost":
        log(f"error: {run.fault or 'a learner shard was lost'}; newest complete checkpoint "
            f"{newest or 'none'}: --resume {folder.path} continues the run")
        return 1
    return 0 if reason != "interrupted" else 130


def _final_evaluation(run: LearnerRun, server: LearnerServer) -> list[Episode]:
    """--eval-episodes episodes of the final policy, spread over the live workers; what no
    worker played (none left, one lost) the learner plays itself."""
    cfg, reporter = run.cfg, server.reporter
    total = cfg.stop.eval_episodes
    if total <= 0:
        return []
    reporter.state = "evaluating"
    reporter.write_status()
    t0 = time.monotonic()
    ev = server.evaluate_final(total)
    episodes = ev.episodes()
    missing = total - len(episodes)
    if missing:
        log(f"evaluation: {len(episodes)} of {total} episodes came from workers; playing "
            f"{missing} here")
        share = Share(missing, cfg.seed + EVAL_SEED_OFFSET + SHARE_SEED_STRIDE * len(ev.shares),
                      sent=True)
        ev.shares[b"(learner)"] = share
        server.evaluator.current = ev  # the status shows this share's progress too

        def tick(done: int) -> None:
            share.done = done
            if time.monotonic() - reporter.last_status >= 0.5:
                reporter.write_status()

        model = run.rule.model
        if run.rule.device.type != "cpu":  # the envs are on the CPU: so is the evaluated copy
            model = copy.deepcopy(model).cpu()
        model.eval()
        share.results = evaluate_episodes(model, cfg.env, missing, seed=share.seed,
                                          env_kwargs=cfg.env_kwargs,
                                          greedy=cfg.stop.eval_greedy, tick=tick)
        server.evaluator.current = None
    played = ev.episodes()
    returns = [ep.ret for ep in played]
    rate = success_rate(played)
    mean, std = mean_std(returns)
    log(f"evaluation over {len(returns)} episodes in {time.monotonic() - t0:.1f}s: "
        f"{mean:.2f} +/- {std:.2f}"
        + ("" if rate is None else f", success in {rate:.0%}"))
    return played


def _thread_failed(args: threading.ExceptHookArgs) -> None:
    """A helper thread (TensorBoard's event writer) that dies of a failed write says so in one
    line; its owner counts the failure and carries on (a3c.runs.metrics). Anything else is a bug
    and shows its traceback."""
    if isinstance(args.exc_value, OSError):
        log(f"{args.thread.name if args.thread else 'a thread'} stopped: {args.exc_value}")
    else:
        threading.__excepthook__(args)


@dataclasses.dataclass
class _Signals:
    """What SIGINT/SIGTERM did once the run was stopping: ``interruptible`` while the final
    evaluation plays (a signal then ends it), else ``skip_evaluation`` (it will not start)."""

    interruptible: bool = False
    skip_evaluation: bool = False


def _install_signal_handlers(server: LearnerServer) -> _Signals:
    """The first SIGINT/SIGTERM stops the run gracefully (final checkpoint, evaluation,
    summary). One while it stops (a second, or the first after the budget ran out) costs the
    final evaluation, never the final checkpoint or the summary."""
    signals = _Signals()

    def handler(signum: int, frame: FrameType | None) -> None:
        if server.stop.reason is None:
            server.stop.request("interrupted")
            log(f"got signal {signum}; stopping after a final checkpoint")
        elif signals.interruptible:
            raise KeyboardInterrupt
        elif not signals.skip_evaluation:
            signals.skip_evaluation = True
            log(f"got signal {signum} while stopping ({server.stop.reason}): the final "
                "checkpoint and summary are written, the final evaluation is skipped")

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return signals
