"""The worker process: handshake, then rollouts and payloads until the learner says stop.

A worker owns its envs and a local model copy, nothing else. The run's config comes from the
learner in the welcome, so ``a3c worker --connect ADDR`` is all a host needs.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType

import torch

from a3c.acting.stepper import Stepper
from a3c.config.algorithms import Algorithm, algorithm, load
from a3c.config.schema import TrainConfig, WorkerOptions
from a3c.config.settings import from_dict, to_argv
from a3c.errors import UserError
from a3c.nn.models import build_model, configure_torch, signature_extra
from a3c.nn.normalize import NormDelta
from a3c.nn.params import FlatParams, model_signature
from a3c.runs.folder import await_learner
from a3c.wire.keys import client_keys
from a3c.wire.protocol import (
    ERROR,
    EVAL,
    EVALUATED,
    HEARTBEAT,
    HELLO,
    PARAMS,
    STOP,
    WELCOME,
    Message,
    ProtocolError,
    Stats,
    evaluated_body,
    parse_eval_request,
    require,
)
from envs import EnvFault, make_vec_env
from envs.wrappers import fault_line
from workers.agents import Agent
from workers.client import LearnerClient
from workers.evaluate import EvalPlayer
from workers.shards import ShardLinks

SEED_STRIDE = 1009
MAX_BYTES = 1 << 30  # what a worker accepts from its learner (parameters can be large)


def say(text: str) -> None:
    """A line to stderr; lost, not fatal, when its file cannot be written (a full disk)."""
    try:
        print(text, file=sys.stderr, flush=True)
    except OSError:
        pass


class Shutdown(Exception):
    """Raised by the signal handler so that a blocking wait ends at once."""


class Pulse:
    """A thread that heartbeats for the main thread while one env step takes longer than a
    heartbeat interval: the learner shows the worker as ``slow`` (the step's duration so
    far), not silent. ``busy`` gives when the current step began (None between steps)."""

    def __init__(self, client: LearnerClient, busy: Callable[[], float | None],
                 interval: float, version: Callable[[], int]):
        self.client, self.busy, self.interval, self.version = client, busy, interval, version
        self.done = threading.Event()
        self.thread = threading.Thread(target=self.run, name="pulse", daemon=True)
        self.thread.start()

    def run(self) -> None:
        while not self.done.wait(self.interval / 2):
            since, now = self.busy(), time.monotonic()
            if since is not None and now - since > self.interval \
                    and now - self.client.last_send > self.interval:
                self.client.try_send(Message(HEARTBEAT, version=self.version(),
                                             body={"slow_s": round(now - since, 1)}))

    def stop(self) -> None:
        self.done.set()
        self.thread.join()


class Session:
    """Envs, model and payload builder for one run, built from a welcome."""

    def __init__(self, welcome: Message):
        body = welcome.body
        if not isinstance(body.get("config"), dict) or not isinstance(body.get("slot"), int):
            raise ProtocolError("body", "welcome needs a config map and a slot")
        self.config_body = body["config"]
        self.cfg: TrainConfig = from_dict(body["config"])
        self.algo: Algorithm = algorithm(self.cfg.algo)
        self.run_id = welcome.run_id
        self.slot = body["slot"]
        seed = self.cfg.seed + SEED_STRIDE * (self.slot + 1)
        torch.manual_seed(seed)
        cfg = self.cfg
        try:
            self.venv = make_vec_env(cfg.env, cfg.envs_per_worker, cfg.env_kwargs,
                                     step_timeout=cfg.run.env_step_timeout)
        except Exception as e:  # the learner made one: this host's env cannot be made
            raise EnvFault(f"making {cfg.env} failed on {socket.gethostname()}: "
                           f"{fault_line(e, 'its constructor')}") from e
        obs_space, act_space = self.venv.single_observation_space, self.venv.single_action_space
        self.model = build_model(cfg, obs_space, act_space)
        self.flat = FlatParams(self.model)
        self.signature = model_signature(self.model, signature_extra(cfg, obs_space, act_space))
        if self.signature != body.get("signature"):
            raise UserError(f"this worker builds model {self.signature} but the learner has "
                            f"{body.get('signature')}: are both running the same version?")
        norm = self.model.norm
        self.norm = (NormDelta(norm, cfg.envs_per_worker, cfg.gamma)
                     if norm is not None else None)
        self.stepper = Stepper(self.venv, self.model, seed, self.norm)
        self.agent: Agent = load(self.algo.agent)(cfg, self.stepper, self.flat, self.slot, seed)
        self.pipelined = self.algo.pipelined(cfg)
        self.evaluator = EvalPlayer(cfg, obs_space, act_space)
        self.version = 0
        self.links: ShardLinks | None = None  # a sharded learner's other shards
        self.load(welcome)

    def same_run(self, welcome: Message) -> bool:
        return (welcome.run_id == self.run_id and welcome.body.get("config") == self.config_body
                and welcome.body.get("signature") == self.signature)

    def load(self, msg: Message) -> None:
        """Take the parameters (and their version) from a welcome or params message; a params
        message without them acknowledges that ours are current. A sharded learner's head
        sends its slice only (workers.shards)."""
        if self.links is not None and msg.kind == PARAMS and msg.tensors:
            self.links.load_head(msg)
        elif msg.tensors or msg.kind != PARAMS:
            require(msg, {"params": (self.flat.numel,)}, {"params": "float32"})
            self.flat.load(msg.tensors["params"])
        self.version = msg.version
        steps = msg.body.get("env_steps")
        if isinstance(steps, int):
            self.agent.on_env_steps(steps)

    def link(self, client: LearnerClient, welcome: Message) -> bool:
        """Connect to the learner's shards the welcome names (if any); False if one did not
        welcome us."""
        if self.links is not None:
            self.links.close()
            self.links = None
        if "shards" not in welcome.body:
            return True
        self.links = ShardLinks(client, welcome, self.flat.data.numpy(),
                                self.cfg.optim.max_grad_norm)
        return self.links.join(welcome.run_id, self.signature)

    def close(self) -> None:
        if self.links is not None:
            self.links.close()
        self.venv.close()


class Worker:
    """The socket loop around a Session. With ``run_id`` it belongs to that run alone and
    refuses the welcome of any other learner it finds at its address."""

    def __init__(self, opts: WorkerOptions, run_id: str = ""):
        self.opts = opts
        self.run_id = run_id
        self.name = opts.name or f"{socket.gethostname()}-{os.getpid()}-{opts.index}"
        curve = (client_keys(opts.keys, opts.key_name or f"worker-{opts.index}")
                 if opts.keys else None)
        self.client = LearnerClient(opts.connect, self.name,
                                    request_timeout=opts.request_timeout,
                                    max_backoff=opts.max_backoff, max_bytes=MAX_BYTES,
                                    curve=curve, log=self.log)
        self.session: Session | None = None
        self.lost_since: float | None = None

    def log(self, text: str) -> None:
        say(f"worker {self.name}: {text}")

    def run(self) -> int:
        try:
            while True:
                welcome = self.handshake()
                if welcome is None:
                    return 0
                self.client.run_id = welcome.run_id
                if self.session is not None and self.session.same_run(welcome):
                    self.session.load(welcome)
                    self.log(f"rejoined run {welcome.run_id} at version {welcome.version}")
                else:
                    if self.session is not None:
                        self.session.close()
                    self.session = Session(welcome)
                    self.log(f"joined run {welcome.run_id} as slot {self.session.slot} "
                             f"({self.session.cfg.algo} on {self.session.cfg.env}, "
                             f"{self.session.cfg.envs_per_worker} envs)")
                self.client.wire_dtype = self.session.cfg.run.wire_dtype
                if not self.session.link(self.client, welcome):
                    time.sleep(min(self.opts.max_backoff, 1.0))
                    continue
                if self.train() == "stop":
                    return 0
        except Shutdown:
            return 0
        except EnvFault as e:
            return self.env_failed(str(e))
        finally:
            if self.session is not None:
                self.session.close()
            self.client.close()

    def env_failed(self, why: str) -> int:
        """An env that cannot go on: tell the learner (which stops the run) and exit; 0 when
        the learner said stop, as for any stop."""
        self.log(f"error: the env failed: {why}")
        reply = self.client.request(Message(ERROR, body={"reason": "env_fault", "detail": why}),
                                    timeout=5.0)
        return 0 if reply is not None and reply.kind == STOP else 1

    def handshake(self) -> Message | None:
        """Hello until welcomed; None when told to stop or out of patience."""
        self.start_patience(time.monotonic())
        while True:
            sig = self.session.signature if self.session is not None else ""
            reply = self.client.request(Message(HELLO, body={
                "host": socket.gethostname(), "pid": os.getpid(), "index": self.opts.index,
                "signature": sig}))
            if reply is not None and reply.kind == WELCOME and self.run_id \
                    and reply.run_id != self.run_id:
                self.log(f"refused the welcome of run {reply.run_id}: this worker belongs to "
                         f"run {self.run_id}")
                time.sleep(min(self.opts.max_backoff, 1.0))
            elif reply is not None and reply.kind == WELCOME:
                self.found_learner()
                return reply
            if reply is not None and reply.kind == STOP:
                self.log(f"learner says stop ({reply.body.get('reason', '')})")
                return None
            if reply is not None and reply.kind == ERROR:
                self.log(f"learner refused hello: {reply.body.get('detail', reply.body)}")
                if reply.body.get("reason") == "signature":
                    raise UserError("the learner runs a different model; not retrying")
                time.sleep(min(self.opts.max_backoff, 1.0))
            self.check_patience()

    def start_patience(self, since: float) -> None:
        """The learner is missed since ``since``: no wait or backoff runs past the patience."""
        if self.lost_since is None:
            self.lost_since = since
            if self.opts.give_up_after:
                self.client.give_up_at = since + self.opts.give_up_after

    def found_learner(self) -> None:
        self.lost_since = self.client.give_up_at = None

    def check_patience(self) -> None:
        """Give up once --give-up-after has passed since the learner was last heard."""
        now = time.monotonic()
        self.start_patience(min(now, self.client.last_send or now))
        assert self.lost_since is not None
        if self.opts.give_up_after and now - self.lost_since >= self.opts.give_up_after - 0.05:
            raise UserError(f"no learner at {self.opts.connect} for "
                            f"{now - self.lost_since:.1f}s; giving up")

    def train(self) -> str:
        """Payloads until stop ('stop') or a new handshake is needed ('hello')."""
        s = self.session
        assert s is not None
        pulse = Pulse(self.client, lambda: s.stepper.busy_since, s.cfg.run.heartbeat_interval,
                      lambda: s.version)
        try:
            return self._train(s)
        finally:
            pulse.stop()

    def _train(self, s: Session) -> str:
        client = self.client
        link = s.links or client  # with shards, each gradient goes out in slices
        interval = s.cfg.run.heartbeat_interval
        agent, pipelined, kind = s.agent, s.pipelined, s.algo.payload
        # a synchronous step may hold our answer up to --sync-timeout
        timeout = self.opts.request_timeout + (0.0 if pipelined else s.cfg.ac.sync_timeout)

        def tick() -> None:
            if time.monotonic() - client.last_send > interval:
                client.send(Message(HEARTBEAT, version=s.version))

        wait0 = client.wait_s
        t_last = time.monotonic()
        pending: int | None = None
        while True:
            version = s.version
            tensors, losses, steps = agent.produce(tick)
            if s.norm is not None:  # what this worker saw, for the learner's statistics
                tensors = {**tensors, **s.norm.take()}
            # Pipelined, the previous payload's reply has usually arrived while this one was
            # computed: the wire's round trip overlaps computation, for one version of lag.
            if pending is not None:
                outcome = self.on_reply(link.wait(pending, timeout))
                if outcome is not None:
                    return outcome
            now = time.monotonic()
            stats = Stats(steps=steps, episodes=s.stepper.take_finished(),
                          sps=steps / max(now - t_last, 1e-9),
                          wait_s=client.wait_s - wait0, losses=losses,
                          env_errors=s.stepper.take_faults())
            t_last, wait0 = now, client.wait_s
            # Pipelined, the next payload rewrites these buffers before the reply: copy them.
            pending = link.send(Message(kind, version=version, body=stats.to_body(),
                                        tensors=tensors), copy=pipelined)
            if not pipelined:
                outcome = self.on_reply(link.wait(pending, timeout))
                pending = None
                if outcome is not None:
                    return outcome

    def on_reply(self, reply: Message | None) -> str | None:
        """Act on the learner's answer to a payload: None to go on, or 'stop' / 'hello'."""
        s = self.session
        assert s is not None
        if reply is None:
            self.check_patience()
            return "hello"
        if reply.kind == PARAMS:
            try:
                s.load(reply)
            except ProtocolError as e:
                self.log(f"bad parameters from the learner ({e}); reconnecting")
                return "hello"
        elif reply.kind == STOP:
            self.log(f"learner says stop ({reply.body.get('reason', '')})")
            return "stop"
        elif reply.kind == EVAL:
            try:
                answer = self.evaluate(reply)
            except ProtocolError as e:
                self.log(f"bad evaluation request from the learner ({e}); reconnecting")
                return "hello"
            return self.on_reply(answer)
        elif reply.kind == ERROR:
            self.log(f"learner rejected our message: {reply.body.get('detail', reply.body)}")
            # not (or no longer) known under this connection: say hello again (after a
            # pause, when the learner refused it: a name still live, or hellos paced)
            if reply.body.get("reason") in ("unknown_worker", "run_id", "identity", "busy"):
                return "hello"
        return None

    def evaluate(self, msg: Message) -> Message | None:
        """Play the evaluation share ``msg`` asks for (heartbeating its progress), report the
        episodes; the learner's answer to the report."""
        s = self.session
        assert s is not None
        request = parse_eval_request(msg.body)
        require(msg, {"params": (s.flat.numel,)}, {"params": "float32"})
        client, interval = self.client, s.cfg.run.heartbeat_interval

        def tick(done: int) -> None:
            if time.monotonic() - client.last_send > interval:
                client.send(Message(HEARTBEAT, version=s.version,
                                    body={"eval_id": request.id, "eval_done": done}))

        started = time.monotonic()
        episodes = s.evaluator.play(msg.tensors["params"], request, tick)
        self.log(f"evaluated version {msg.version}: {len(episodes)} episodes in "
                 f"{time.monotonic() - started:.1f}s")
        return client.request(Message(EVALUATED, version=s.version,
                                      body=evaluated_body(request.id, episodes)))


def _raise_shutdown(signum: int, frame: FrameType | None) -> None:
    raise Shutdown


def run_worker(opts: WorkerOptions) -> int:
    """One worker process (or, with --workers K > 1, K of them as child processes)."""
    if opts.workers > 1:
        return _run_many(opts)
    configure_torch()
    signal.signal(signal.SIGTERM, _raise_shutdown)
    signal.signal(signal.SIGINT, _raise_shutdown)
    run_id = ""
    if opts.join:
        try:
            address, run_id = await_learner(
                opts.join, opts.give_up_after,
                lambda text: say(f"worker {opts.name or opts.index}: {text}"))
        except Shutdown:
            return 0
        opts = dataclasses.replace(opts, connect=address)
    return Worker(opts, run_id).run()


def _run_many(opts: WorkerOptions) -> int:
    """Start ``opts.workers`` single workers with the same entry point; wait for all."""
    children = []
    for i in range(opts.workers):
        child = dataclasses.replace(opts, workers=1, index=opts.index + i)
        children.append(subprocess.Popen([sys.executable, "-m", "a3c.app.cli", "worker",
                                           *to_argv(child)]))

    def forward(signum: int, frame: FrameType | None) -> None:
        for c in children:
            if c.poll() is None:
                c.send_signal(signum)

    signal.signal(signal.SIGTERM, forward)
    signal.signal(signal.SIGINT, forward)
    codes = [c.wait() for c in children]
    return max(codes, key=abs)
