"""The zygote ``launch`` forks its processes from: one Python that imports torch, the learner's
and the worker's code once, then forks the learner, each worker and each restart from that
warm image. Three Pythons each importing torch on two cores took 2.8 s of a 4.5 s CartPole run;
a fork takes milliseconds.

A child runs exactly what ``python -m a3c.app.cli ARGV`` runs (the same entry point a multi-host
run starts by hand), in a session of its own, with its output appended to its log, the given
bytes on its standard input, the launcher's environment at the time of the request, and SIGTERM
when the zygote dies (as a Popen child gets it when the launcher dies). Its working folder and
its import path are the zygote's: a process whose folder or PYTHONPATH has changed since gets a
new zygote (``zygote()``). It ends with ``os._exit`` after its atexit handlers and a flush:
every file it writes is closed by then, and the interpreter's teardown (0.3-0.7 s with torch
loaded) is skipped.

The protocol is JSON lines: the launcher writes ``{"argv", "log", "stdin", "env"}`` on
the zygote's standard input; the zygote answers ``{"pid": N}`` and, once that child has exited,
``{"exited": N, "code": C}`` (C negative: killed by signal -C, as Popen's returncode). The
zygote runs in a session of its own (a signal to the launcher's process group does not reach
it), exits when its standard input closes (a child still running then gets SIGTERM), and gets
SIGTERM when the launcher dies.
"""

from __future__ import annotations

import atexit
import base64
import ctypes
import io
import json
import os
import select
import signal
import subprocess
import sys
import time
import traceback
from typing import IO, Any

from a3c.runs.folder import is_process, process_start

# Imported once, before the first fork: torch and everything the learner and worker import.
PRELOAD = ("a3c.app.cli", "learner.main", "workers.worker")


def parent_death_signal() -> None:
    """In a child: get SIGTERM when the parent dies, so nothing is orphaned (Linux)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _run_child(req: dict[str, Any], zygote: int) -> None:
    """In the forked child: become the process the request names; never returns."""
    code = 1
    try:
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # as a new Python has it
        os.setsid()
        parent_death_signal()
        if os.getppid() != zygote:  # the zygote died before the line above took effect
            os._exit(1)
        os.environ.clear()
        os.environ.update(req["env"])
        fd = os.open(req["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        os.close(null)
        sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
        sys.stdin = io.TextIOWrapper(io.BytesIO(base64.b64decode(req["stdin"])))
        # preloaded by serve(); not at import, so launch starts the zygote first
        # preloaded by serve(); not imported at the top, so that launch starts the zygote first
        from a3c.app.cli import main

        try:
            code = main(req["argv"])
        except SystemExit as e:  # argparse's usage errors
            code = e.code if isinstance(e.code, int) else 1
        except BaseException:
            traceback.print_exc()
            code = 1
        atexit._run_exitfuncs()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def serve() -> None:
    """The zygote's loop: fork what is asked for, report what exits, end at end of input
    (a child still running then gets SIGTERM)."""
    for name in PRELOAD:
        try:
            __import__(name)
        except Exception:  # noqa: BLE001 - the child imports it again and its log says why
            pass
    requests = sys.stdin.fileno()
    out = sys.stdout.buffer
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    signal.set_wakeup_fd(wake_w)
    children: set[int] = set()
    pending = b""

    def reply(obj: dict[str, Any]) -> None:
        out.write(json.dumps(obj).encode() + b"\n")
        out.flush()

    def reap() -> None:
        for pid in list(children):
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                children.discard(pid)
                reply({"exited": pid, "code": os.waitstatus_to_exitcode(status)})

    while True:
        ready, _, _ = select.select([requests, wake_r], [], [])
        if wake_r in ready:
            try:
                os.read(wake_r, 4096)
            except BlockingIOError:
                pass
            reap()
        if requests not in ready:
            continue
        data = os.read(requests, 1 << 20)
        if not data:  # the launcher is gone or done: no teardown of what it imported
            os._exit(0)
        *lines, pending = (pending + data).split(b"\n")
        for line in lines:
            req = json.loads(line)
            me = os.getpid()
            pid = os.fork()
            if pid == 0:
                os.close(wake_r)
                os.close(wake_w)
                _run_child(req, me)
            children.add(pid)
            reply({"pid": pid})
        reap()  # one that died at once


class Zygote:
    """The launcher's side: start the zygote, ask it for children, collect their exits."""

    def __init__(self) -> None:
        self.path, self.cwd = os.environ.get("PYTHONPATH"), os.getcwd()  # its children's
        self.proc = subprocess.Popen([sys.executable, "-m", "a3c.app.zygote"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     start_new_session=True, preexec_fn=parent_death_signal)
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.requests: IO[bytes] = self.proc.stdin
        self.replies = self.proc.stdout.fileno()
        os.set_blocking(self.replies, False)
        self.buffer = b""
        self.codes: dict[int, int] = {}
        self.pids: list[int] = []  # forked, not yet handed out
        self.forked: list[int] = []
        self.gone = False  # its output ended: the exit codes of its children are unknown

    def alive(self) -> bool:
        return not self.gone and self.proc.poll() is None

    def running(self) -> bool:
        """Whether a child it forked may still run."""
        self.pump(0)
        return any(pid not in self.codes for pid in self.forked)

    def spawn(self, argv: list[str], log: str, stdin: bytes | None) -> ZygoteChild:
        """Fork ``python -m a3c.app.cli ARGV`` (it waits for the zygote's imports the first
        time)."""
        req = {"argv": argv, "log": log, "stdin": base64.b64encode(stdin or b"").decode(),
               "env": dict(os.environ)}
        try:
            self.requests.write(json.dumps(req).encode() + b"\n")
            self.requests.flush()
        except (BrokenPipeError, ValueError):  # it died, or was closed
            self.gone = True
        while not self.pids:
            if self.gone:
                raise OSError("the launcher's zygote process exited")
            self.pump(None)
        return ZygoteChild(self, self.pids.pop(0))

    def pump(self, timeout: float | None) -> None:
        """Read what the zygote has said within ``timeout`` seconds (None: until it says
        something)."""
        if self.gone:
            if timeout:
                time.sleep(min(timeout, 0.05))
            return
        ready, _, _ = select.select([self.replies], [], [], timeout)
        if not ready:
            return
        try:
            data = os.read(self.replies, 65536)
        except BlockingIOError:
            return
        if not data:
            self.gone = True
            return
        self.buffer += data
        *lines, self.buffer = self.buffer.split(b"\n")
        for line in lines:
            msg = json.loads(line)
            if "pid" in msg:
                self.pids.append(int(msg["pid"]))
                self.forked.append(int(msg["pid"]))
            else:
                self.codes[int(msg["exited"])] = int(msg["code"])

    def close(self) -> None:
        try:
            self.requests.close()
        except BrokenPipeError:
            pass
        try:  # at once, unless it is still importing (a launch that failed fast)
            self.proc.wait(timeout=0.2)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class ZygoteChild:
    """The part of subprocess.Popen that the launcher uses, for a child of the zygote."""

    LOST = 255  # its exit code, when the zygote died before reporting it

    def __init__(self, zygote: Zygote, pid: int):
        self.zygote = zygote
        self.pid = pid

        self.start = process_start(pid)

    @property
    def returncode(self) -> int | None:
        code = self.zygote.codes.get(self.pid)
        if code is None and self.zygote.gone:

            if not is_process(self.pid, self.start):
                self.zygote.codes[self.pid] = code = self.LOST
        return code

    def poll(self) -> int | None:
        self.zygote.pump(0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            left = 0.05 if deadline is None else deadline - time.monotonic()
            if left <= 0:
                raise subprocess.TimeoutExpired(str(self.pid), timeout or 0.0)
            self.zygote.pump(min(left, 0.05))
        return code

    def send_signal(self, signum: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, signum)
            except ProcessLookupError:
                pass


_ZYGOTE: Zygote | None = None


def zygote() -> Zygote:
    """This process's zygote, started on first use, and again if it died or this process's
    working folder or PYTHONPATH changed since (its children would not import from there). It
    outlives one launch: a second run from the same process (train() twice) forks at once."""
    global _ZYGOTE
    old = _ZYGOTE
    if (old is not None and old.alive() and old.cwd == os.getcwd()
            and old.path == os.environ.get("PYTHONPATH")):
        return old
    if old is not None and not old.running():
        old.close()  # else it ends with this process, after the children it forked
    _ZYGOTE = Zygote()
    atexit.register(_ZYGOTE.close)
    return _ZYGOTE


def launch_main() -> int:
    """The ``launch`` command. The zygote starts first, so that its imports (1.3 s) overlap
    this process's own and its parsing of the command line (0.2 s); not for --help or the
    Ray backend, which fork nothing."""
    argv = sys.argv[1:]
    quick = {"-h", "--help", "--version", "--backend=ray"}
    pairs = zip(argv, argv[1:], strict=False)
    if not quick.intersection(argv) and ("--backend", "ray") not in pairs:
        zygote()
    from a3c.app.cli import launch_main as main  # start-up cost: after the zygote has started

    return main(argv)


if __name__ == "__main__":
    serve()
