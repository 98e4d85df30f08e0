"""``launch``: one learner and N workers as separate OS processes, supervised, with a live view.

The processes run the very entry points a multi-host run starts by hand (``a3c learner ...``
and ``a3c worker --connect ...``), forked from a zygote that imported torch and their code once
(a3c.app.zygote); the launcher only spawns, restarts, watches the learner's status.json and prints
the end. It never imports torch.

The learner gets the config the launcher resolved as one YAML document on its standard input
(``a3c learner --config -``), the same file ``a3c config --yaml`` prints, so nothing is rebuilt
from flags. Without ``--bind`` the learner binds a free loopback port of its own choosing, so
runs side by side never share one. The workers start beside the learner but connect only once
it listens: ``a3c worker --join RUN_DIR`` reads the address it bound and its run id from its
status.json and refuses the welcome of any other run. Each worker gets its name on the wire
from here (``--name``), the name the status table shows for it, and keeps it across restarts.
A start that fails removes the run folder it made.
"""

from __future__ import annotations

import dataclasses
import html
import io
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live

from a3c.app.zygote import Zygote, ZygoteChild, zygote
from a3c.config.resolve import DEFAULT, FLAG, Resolved
from a3c.config.schema import WorkerOptions
from a3c.config.settings import to_argv
from a3c.errors import UserError
from a3c.runs.folder import RunDir, default_run_dir, is_process, read_json
from a3c.runs.status import plain_line, rich_table
from a3c.wire.transport import check_bindable
from envs import check_spec

FREE_PORT = "tcp://127.0.0.1:*"  # the learner binds a port the system chooses


def free_port() -> int:
    """A loopback port free now (for a rendezvous whose port must be named in advance)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])

POLL_S = 0.2
PLAIN_EVERY_S = 2.0
WORKER_GRACE_S = 5.0
LEARNER_GRACE_S = 60.0


@dataclass
class Child:
    """One supervised process."""

    name: str
    argv: list[str]
    log_path: Path
    stdin: bytes | None = None  # the process's standard input
    proc: ZygoteChild | None = None
    restarts: deque[float] = field(default_factory=deque)
    restart_at: float | None = None

    def start(self, forks: Zygote) -> None:
        self.proc = forks.spawn(self.argv, str(self.log_path), self.stdin)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, signum: int) -> None:
        if self.alive():
            assert self.proc is not None
            try:
                self.proc.send_signal(signum)
            except ProcessLookupError:
                pass


class Launcher:
    """Spawns and supervises; the learner decides when the run ends."""

    def __init__(self, resolved: Resolved):

        self.forks = zygote()  # its imports go on while this process checks and prepares

        cfg, lopts, opts = resolved.cfg, resolved.learner, resolved.launch
        check_spec(cfg.env)
        self.cfg, self.opts = cfg, opts
        bind = FREE_PORT if resolved.sources.get("bind", DEFAULT) == DEFAULT else lopts.bind
        check_bindable(bind)  # a busy --bind fails here, before any process starts
        self.run = RunDir(Path(lopts.run_dir) if lopts.run_dir
                          else default_run_dir(cfg.env, cfg.algo))
        if self.run.holds_run() and not lopts.resume:
            raise UserError(f"{self.run.path} already holds a run; pass a new --run-dir "
                            f"(or --resume {self.run.path} to continue it)")
        self.made_folder = not self.run.path.exists()
        self.run.logs.mkdir(parents=True, exist_ok=True)
        # the first synchronous step waits for the workers started here, unless told otherwise
        source = resolved.sources.get("expect_workers", DEFAULT)
        given = source == FLAG or source.startswith("--config")
        learners_bind = lopts.learners_bind
        if lopts.learners > 1 and resolved.sources.get("learners_bind", DEFAULT) == DEFAULT:
            learners_bind = f"tcp://127.0.0.1:{free_port()}"  # runs side by side never share
        self.lopts = dataclasses.replace(
            lopts, bind=bind, run_dir=str(self.run.path), learners_bind=learners_bind,
            expect_workers=lopts.expect_workers if given else opts.workers)
        config = Resolved(cfg, self.lopts).yaml().encode()
        self.learner = Child("learner", ["learner", "--config", "-", "--no-preset"],
                             self.run.logs / "learner.log", stdin=config)
        # --learner-shards K: shards 1 .. K-1 beside the head, each on a free loopback port
        self.shards = [Child(f"shard-{i}", ["shard", "--join", str(self.run.path),
                                            "--index", str(i), "--keys", lopts.keys],
                             self.run.logs / f"shard-{i}.log")
                       for i in range(1, lopts.learner_shards)]
        # --learners K: data-parallel ranks 1 .. K-1, joining the head's rendezvous
        self.shards += [Child(f"rank-{i}", ["rank", "--connect", learners_bind,
                                            "--rank", str(i)], self.run.logs / f"rank-{i}.log")
                        for i in range(1, lopts.learners)]
        self.workers = []
        self.names: list[str] = []  # each worker's identity on the wire, made here alone
        host = socket.gethostname()
        for i in range(opts.workers):
            name = f"{host}-{os.getpid()}-{i}"
            wopts = WorkerOptions(join=str(self.run.path), index=i, name=name, keys=lopts.keys)
            self.names.append(name)
            self.workers.append(Child(f"worker-{i}", ["worker", *to_argv(wopts)],
                                      self.run.logs / f"worker-{i}.log"))
        self.interrupts = 0
        self.gave_up = False
        self.started = 0.0
        self.listened = False  # the learner has served (its status.json names it)
        self.start_error = ""  # the learner's one-line reason, when it never served
        self.notebook = False  # show the live table in a Jupyter cell (train() sets it)
        self.told: set[str] = set()  # env faults (by message) and rejections (by reason) shown

    def on_signal(self, signum: int, frame: Any) -> None:
        self.interrupts += 1
        if self.interrupts == 1:
            print("\nlaunch: stopping (final checkpoint); press Ctrl-C again to kill",
                  file=sys.stderr, flush=True)
            self.learner.signal(signal.SIGTERM)
        else:
            for c in [self.learner, *self.shards, *self.workers]:
                c.signal(signal.SIGKILL)

    def run_all(self, signals: bool = True) -> int:
        """Start everything, supervise until the learner exits, clean up; the exit code.
        ``signals``: Ctrl-C and SIGTERM stop the run (only the main thread can take them)."""
        if signals:
            signal.signal(signal.SIGINT, self.on_signal)
            signal.signal(signal.SIGTERM, self.on_signal)
        self.started = time.time()
        try:
            self.learner.start(self.forks)
            for w in [*self.shards, *self.workers]:
                w.start(self.forks)
        except OSError as e:  # the zygote died before it forked them
            print(f"launch: could not start the learner and workers: {e}; `{sys.executable} "
                  f"-m a3c.app.zygote < /dev/null` shows why", file=sys.stderr, flush=True)
            for c in [self.learner, *self.shards, *self.workers]:
                c.signal(signal.SIGKILL)
            if self.made_folder and not self.run.holds_run():
                shutil.rmtree(self.run.path, ignore_errors=True)
            return 1
        try:
            self._supervise()
        finally:
            self._shutdown()
        return self._report()

    def _processes(self) -> dict[str, str]:
        """Worker name (as the learner knows it: the one given here) -> process state."""
        out = {}
        for name, w in zip(self.names, self.workers, strict=True):
            if w.proc is not None:
                state = "running" if w.alive() else f"exited {w.proc.returncode}"
                if w.restart_at is not None:
                    state = "restarting"
                out[name] = state
        return out

    def _supervise(self) -> None:
        live = sys.stdout.isatty() and not self.opts.plain
        display: Any = None
        if self.notebook:  # train() in Jupyter: the table in the cell's output
            display = NotebookTable()
        elif live:
            display = Live(refresh_per_second=4, transient=False)
            display.start()
        last_plain = 0.0
        try:
            while self.learner.alive():
                now = time.monotonic()
                status = read_json(self.run.status)
                if isinstance(status, dict) and self.learner.proc is not None and (
                        status.get("pid") != self.learner.proc.pid
                        or not is_process(status["pid"], status.get("pid_start"))):
                    # a previous learner's (a resumed run, or a restarted container's, whose
                    # learner has the same pid again): not ours yet
                    status = None
                self.listened = self.listened or status is not None
                self._restart_workers(now, status if isinstance(status, dict) else {})
                if isinstance(status, dict):
                    self._tell_faults(status)
                    self._tell_rejections(status)
                if isinstance(status, dict):
                    if display is not None:
                        display.update(rich_table(status, self._processes()))
                    elif now - last_plain >= PLAIN_EVERY_S:
                        last_plain = now
                        print(plain_line(status), flush=True)
                elif display is not None:
                    display.update("starting the learner and workers...")
                self._wait_learner(POLL_S)
        finally:
            if display is not None:
                status = read_json(self.run.status)
                if isinstance(status, dict):
                    display.update(rich_table(status, self._processes()), refresh=True)
                display.stop()

    def _tell_faults(self, status: dict[str, Any]) -> None:
        """Each new kind of env fault, once, as one line (the table counts them)."""
        faults = status.get("env_faults")
        for f in faults if isinstance(faults, list) else []:
            why = f.get("why") if isinstance(f, dict) else None
            if not isinstance(why, str) or why in self.told:
                continue
            self.told.add(why)
            name = f.get("worker")
            who = (f"worker-{self.names.index(name)}" if name in self.names else str(name))
            env = f.get("env")
            where = who + (f" env {env}" if isinstance(env, int) and env >= 0 else "")
            if status.get("stop_reason") == "env_error":
                continue  # the run's error line says it
            restart = self.cfg.run.env_errors == "restart"
            print(f"launch: {where}: the env failed: {why}"
                  + ("; made it again, its episode dropped (counted as env_errors)"
                     if restart else ""), file=sys.stderr, flush=True)

    def _tell_rejections(self, status: dict[str, Any]) -> None:
        """Each reason the learner rejected messages for, once, with its last detail."""
        rejections = status.get("rejections")
        for r in rejections if isinstance(rejections, list) else []:
            reason = r.get("reason") if isinstance(r, dict) else None
            if not isinstance(reason, str) or f"rejected:{reason}" in self.told:
                continue
            self.told.add(f"rejected:{reason}")
            name = r.get("worker")
            who = (f"worker-{self.names.index(name)}" if name in self.names else str(name))
            print(f"launch: the learner rejected a message from {who} ({reason}): "
                  f"{r.get('detail')}; the worker was told, the table counts them",
                  file=sys.stderr, flush=True)

    def _restart_workers(self, now: float, status: dict[str, Any]) -> None:
        if status.get("stop_reason") or self.interrupts or self.gave_up:
            return
        for w in self.workers:
            # A worker exits 0 only when told to stop; anything else is a failure to repair.
            if w.alive() or (w.proc is not None and w.proc.returncode == 0):
                continue
            if w.restart_at is None:
                code = w.proc.returncode if w.proc is not None else None
                while w.restarts and now - w.restarts[0] > 600:
                    w.restarts.popleft()
                if len(w.restarts) >= self.opts.max_restarts:
                    print(f"launch: {w.name} died {len(w.restarts) + 1} times in 10 minutes "
                          f"(last exit {code}); giving up, see {w.log_path}",
                          file=sys.stderr, flush=True)
                    self.gave_up = True
                    self.learner.signal(signal.SIGTERM)
                    return
                delay = min(30.0, 2.0 ** len(w.restarts))
                why = _last_error(w.log_path)
                print(f"launch: {w.name} exited with {code}" + (f" ({why})" if why else "")
                      + f"; restarting in {delay:.0f}s", file=sys.stderr, flush=True)
                w.restart_at = now + delay
            elif now >= w.restart_at:
                w.restarts.append(now)
                w.restart_at = None
                if not self.forks.alive():  # killed: its children had SIGTERM
                    self.forks = zygote()
                w.start(self.forks)

    def _wait_learner(self, seconds: float) -> None:
        assert self.learner.proc is not None
        try:
            self.learner.proc.wait(timeout=seconds)
        except subprocess.TimeoutExpired:
            pass

    def _shutdown(self) -> None:
        """Give the learner time to finish, then workers their stop, then force. Workers
        the learner's last roster does not hold (a learner that never listened, a run that
        ended before they joined) wait for nothing: they are told to go at once."""
        self._wait_learner(LEARNER_GRACE_S)
        self.learner.signal(signal.SIGKILL)
        graced = [*self.shards, *self._joined()] if self.listened else []
        everyone = [*self.shards, *self.workers]
        steps = ((None, WORKER_GRACE_S, graced), (signal.SIGTERM, 2.0, everyone),
                 (signal.SIGKILL, 2.0, everyone))
        for sig, grace, group in steps:
            deadline = time.monotonic() + grace
            for w in group:
                if sig is not None:
                    w.signal(sig)
                if w.proc is not None:
                    try:
                        w.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                    except subprocess.TimeoutExpired:
                        pass
        for c in [self.learner, *self.shards, *self.workers]:
            if c.proc is not None:
                c.proc.wait()

    def _joined(self) -> list[Child]:
        """The workers in this learner's last status (told to stop by it, or about to be)."""
        status = read_json(self.run.status)
        if not isinstance(status, dict) or self.learner.proc is None \
                or status.get("pid") != self.learner.proc.pid:
            return []
        names = {row.get("name") for row in status.get("workers", [])
                 if isinstance(row, dict)}
        return [w for name, w in zip(self.names, self.workers, strict=True) if name in names]

    def _report(self) -> int:
        proc = self.learner.proc
        code = proc.returncode if proc is not None and proc.returncode is not None else 1
        fresh = self.run.summary.exists() and self.run.summary.stat().st_mtime >= self.started
        summary = read_json(self.run.summary) if fresh else None
        if not isinstance(summary, dict) and not self.listened:
            return self._failed_start(code)
        errors = _error_lines(self.learner.log_path)
        if not isinstance(summary, dict):
            print(f"launch: the learner exited with {code} before finishing the run; "
                  f"its log ({self.learner.log_path}) ends:", file=sys.stderr)
            print(_tail(self.learner.log_path), file=sys.stderr, flush=True)
            free = shutil.disk_usage(self.run.path).free if self.run.path.exists() else None
            if free is not None and free < FULL_DISK_BYTES:
                print(f"launch: the disk of {self.run.path} is full ({free:,} bytes free): "
                      f"its checkpoints and logs could not be written. Free space, then "
                      f"launch --resume {self.run.path}", file=sys.stderr, flush=True)
            return code if code else 1
        final = read_json(self.run.status)
        if isinstance(final, dict):
            self._tell_faults(final)
        print(summary_text(summary), flush=True)
        if code and errors:
            print(errors[-1], file=sys.stderr, flush=True)
        if self.gave_up:
            return 1
        return code


    def _failed_start(self, code: int | None) -> int:
        """The learner never served: say why in its own words, and leave no half-made run
        folder (one that this launch made and nothing wrote a run into)."""
        errors = _error_lines(self.learner.log_path)
        if errors:
            self.start_error = errors[-1].removeprefix("error: ")
            print(errors[-1], file=sys.stderr, flush=True)
        else:
            print(f"launch: the learner exited with {code} before it listened; its log "
                  f"ends:\n{_tail(self.learner.log_path, 40)}", file=sys.stderr, flush=True)
        if self.made_folder and not self.run.holds_run():
            shutil.rmtree(self.run.path, ignore_errors=True)
        return code if code else 1


FULL_DISK_BYTES = 1 << 20  # less free than this where the run folder lies: a full disk


class NotebookTable:
    """The live table as one output of a Jupyter cell, updated in place (IPython's display
    ids), with the interface of rich's Live that the launcher uses."""

    EVERY_S = 0.5

    def __init__(self) -> None:
        from IPython.display import HTML, display  # an optional extra: only in a notebook

        self.html = HTML
        self.handle = display(HTML("<pre>starting the learner and workers...</pre>"),
                              display_id=True)
        self.last = 0.0

    def update(self, renderable: Any, refresh: bool = False) -> None:
        now = time.monotonic()
        if not refresh and now - self.last < self.EVERY_S:
            return
        self.last = now
        console = Console(width=110, record=True, file=io.StringIO(), force_jupyter=False)
        console.print(renderable)
        self.handle.update(self.html(f"<pre>{html.escape(console.export_text())}</pre>"))

    def stop(self) -> None:
        pass


ERROR_LINE = re.compile(r"^(?:learner \[\s*[\d.]+s\]: |worker \S+: )?(error: .*)$")


def summary_text(s: dict[str, Any]) -> str:
    """The final one-screen summary of a run."""
    reason = s.get("stop_reason")
    window = s.get("return_window")
    checks = s.get("confirmations") or []
    if s.get("solved") and checks:
        head = (f"solved: the evaluation of the final parameters {checks[-1]['eval_mean']:.1f}"
                f" >= {s.get('target_return')} (after the training window reached it: "
                f"{checks[-1]['window']:.1f}"
                + (f"; {len(checks) - 1} earlier check(s) fell short)" if len(checks) > 1
                   else ")"))
    elif s.get("solved"):
        head = (f"solved: mean return of the last episodes {window:.1f} >= "
                f"{s.get('target_return')}")
    else:
        head = f"not solved (stopped by {reason})"
        if checks:
            head += (f"; the training window reached the target {len(checks)} time(s), the "
                     f"evaluations fell short (best "
                     f"{max(_or_inf(c.get('eval_mean')) for c in checks):.1f})")
    lines = [
        head,
        f"  {s['env_steps']:,} env steps, {s['updates']:,} updates, {s['episodes']:,} "
        f"episodes in {s['wall_s']:.1f}s of training",
    ]
    if s.get("eval_episodes"):
        how = "the most likely actions" if s.get("eval_greedy") else "actions sampled"
        rate = s.get("eval_success_rate")
        lines.append(f"  evaluation: {s['eval_return_mean']:.2f} +/- {s['eval_return_std']:.2f} "
                     f"over {s['eval_episodes']} episodes"
                     + ("" if rate is None else f", success in {rate:.0%} of them"))
        rule = (f"the stop rule judges the mean of the last {s.get('target_window')} "
                "training episodes" if s.get("stop_on", "window") == "window" else
                f"the window of {s.get('target_window')} training episodes reaching the "
                "target starts this evaluation, which must reach it too")
        lines.append(f"  ({rule}; the evaluation plays {s['eval_episodes']} new episodes "
                     f"of the final parameters, {how})")
    best = s.get("best_eval")
    if best:
        lines.append(f"  best evaluation during training: {best['mean']:.2f} over "
                     f"{best['episodes']} episodes at {best['env_steps']:,} env steps "
                     f"({best['checkpoint']})")
    if s.get("env_errors"):
        lines.append(f"  env errors: {s['env_errors']:,} (an env raised, hung or returned NaN "
                     f"or Inf: each kind in summary.json's env_faults)")
    failures = s.get("write_failures") or {}
    if failures:
        lines.append("  writes that failed (disk full?): "
                     + ", ".join(f"{k} {v}" for k, v in sorted(failures.items())))
    final = "" if s.get("final_checkpoint_written", True) else (
        " (the newest complete one: a learner shard was lost)"
        if s.get("stop_reason") == "shard_lost" else " (the final one failed)")
    lines += [f"  run folder:  {s['run_dir']}",
              f"  checkpoint:  {s['checkpoint']}{final}",
              f"  TensorBoard: tensorboard --logdir {s['tensorboard_logdir']}"]
    return "\n".join(lines)


def _or_inf(x: float | None) -> float:
    return -math.inf if x is None else x


def _error_lines(path: Path) -> list[str]:
    """The ``error:`` lines near the end of a process log (its one-line reasons), without
    the learner's time stamp."""
    lines = (ERROR_LINE.match(line) for line in _tail(path, 40).splitlines())
    return [m.group(1) for m in lines if m is not None]


EXCEPTION_LINE = re.compile(r"^(?:[\w.]+\.)?\w*(?:Error|Exception|Interrupt|Exit)\b.*")


def _last_error(path: Path) -> str:
    """The last exception line (``ValueError: ...``) or ``error:`` line of a process log:
    why it exited, on the terminal and not only in its log."""
    for line in reversed(_tail(path, 60).splitlines()):
        line = line.strip()
        m = ERROR_LINE.match(line)
        if m is not None or EXCEPTION_LINE.match(line):
            return (m.group(1) if m is not None else line)[:300]
    return ""


def _tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def launch(resolved: Resolved) -> int:
    """Run ``launch`` to its end; the exit code."""
    return Launcher(resolved).run_all()
