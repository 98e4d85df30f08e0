"""The worker's connection to the learner: a DEALER with Lazy Pirate retries.

A request ends without a reply in two ways. The learner's connection drops (a socket monitor
sees it at once, e.g. when the learner is killed): the request is lost, ZeroMQ reconnects by
itself, and the caller says hello again after a short backoff. Or nothing comes back within
the timeout: the socket is closed (LINGER 0), and after a capped exponential backoff a new one
connects. Either way a learner restarted from a checkpoint is rejoined without restarting the
worker.

Each connection's ZeroMQ routing id is the worker's name and a random token,
``NAME~<16 hex digits>``: the learner shows and logs the name only, so nobody who reads a
status file or a log can send as a live worker (the learner refuses a second connection that
claims a live worker's name, and under CURVE binds each name to its key). ``give_up_at`` (a
monotonic time) bounds every wait and backoff, so a worker gives up when its patience ends.

The socket belongs to the worker's main thread, and to its pulse (``workers.worker.Pulse``)
while the main thread is inside a slow env step: ``lock`` is held around every use.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable

import zmq
from zmq.utils.monitor import recv_monitor_message

from a3c.wire.keys import ClientKeys
from a3c.wire.protocol import STOP, Message, ProtocolError, decode
from a3c.wire.transport import connect_dealer, recv, routing_id, send

MONITORED = (zmq.EVENT_DISCONNECTED | zmq.EVENT_HANDSHAKE_FAILED_AUTH
             | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL)


class LearnerClient:
    """Request/reply to one learner, tolerant of its absence."""

    def __init__(self, address: str, identity: str, *, request_timeout: float,
                 max_backoff: float, max_bytes: int, curve: ClientKeys | None = None,
                 log: Callable[[str], None] | None = None):
        self.address = address
        self.identity = identity
        self.request_timeout = request_timeout
        self.max_backoff = max_backoff
        self.max_bytes = max_bytes
        self.curve = curve
        self.log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.ctx = zmq.Context()
        self.sock: zmq.Socket | None = None
        self.monitor: zmq.Socket | None = None
        self.poller = zmq.Poller()
        self.seq = 0
        self.run_id = ""
        self.backoff = 0.0
        self.last_send = 0.0
        self.bytes_out = 0
        self.bytes_in = 0
        self.rejected = 0
        self.wait_s = 0.0
        self.auth_failures = 0
        self.wire_dtype = "float32"  # the run's --wire-dtype, from the welcome
        self.give_up_at: float | None = None  # no wait or backoff runs past this
        self.lock = threading.RLock()  # around every use of the socket
        self._connect()

    def _connect(self) -> None:
        self.sock = connect_dealer(self.ctx, self.address, routing_id(self.identity),
                                   max_bytes=self.max_bytes, curve=self.curve)
        self.monitor = self.sock.get_monitor_socket(MONITORED)
        self.poller = zmq.Poller()
        self.poller.register(self.sock, zmq.POLLIN)
        self.poller.register(self.monitor, zmq.POLLIN)

    def _close(self) -> None:
        if self.sock is not None:
            self.sock.disable_monitor()
            assert self.monitor is not None
            self.monitor.close(0)
            self.sock.close(0)
            self.sock = self.monitor = None

    def _back_off(self, why: str) -> None:
        self.backoff = min(self.max_backoff, max(0.25, self.backoff * 2))
        pause = self.backoff
        if self.give_up_at is not None:
            pause = max(0.0, min(pause, self.give_up_at - time.monotonic()))
        self.log(f"{why}; retrying in {pause:.2f}s")
        time.sleep(pause)

    def reconnect(self) -> None:
        """Drop the socket and its queued messages, back off, connect again."""
        self._close()
        self._back_off(f"no reply from learner at {self.address}; reconnecting")
        self._connect()

    def send(self, msg: Message, copy: bool = False) -> int:
        """Stamp ``msg`` with this worker's identity, run id and a new sequence number; send.

        With ``copy=False`` the tensor buffers must stay untouched until the reply arrives.
        Returns the sequence number its reply will carry.
        """
        with self.lock:
            assert self.sock is not None
            self.seq += 1
            msg.seq = self.seq
            msg.worker_id = self.identity
            msg.run_id = self.run_id
            try:
                self.bytes_out += send(self.sock, msg, copy=copy, wire_dtype=self.wire_dtype)
            except zmq.Again:
                pass  # queue full: the learner is gone or swamped; the request will time out
            self.last_send = time.monotonic()
            return self.seq

    def request(self, msg: Message, timeout: float | None = None) -> Message | None:
        """Send ``msg`` and wait for its reply (or a STOP). None if it was lost."""
        return self.wait(self.send(msg), timeout)

    def wait(self, seq: int, timeout: float | None = None) -> Message | None:
        """The reply to request ``seq`` (or a STOP). None if the request was lost: the
        connection dropped (backed off) or the timeout passed (reconnected)."""
        with self.lock:
            return self._wait(seq, timeout)

    def _wait(self, seq: int, timeout: float | None) -> Message | None:
        start = time.monotonic()
        deadline = start + (timeout if timeout is not None else self.request_timeout)
        if self.give_up_at is not None:
            deadline = min(deadline, max(self.give_up_at, start + 0.05))
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.wait_s += time.monotonic() - start
                self.reconnect()
                return None
            events = dict(self.poller.poll(int(remaining * 1000) + 1))
            if self.monitor in events and self._connection_lost():
                self.wait_s += time.monotonic() - start
                self._back_off(f"lost the connection to the learner at {self.address}")
                return None
            if self.sock not in events:
                continue
            reply = self._receive()
            if reply is not None and (reply.seq == seq or reply.kind == STOP):
                self.wait_s += time.monotonic() - start
                self.backoff = 0.0
                return reply

    def _connection_lost(self) -> bool:
        """Drain monitor events; True if the connection dropped or its handshake failed."""
        lost = False
        assert self.monitor is not None
        while self.monitor.poll(0):
            event = recv_monitor_message(self.monitor)["event"]
            if event != zmq.EVENT_DISCONNECTED:
                self.auth_failures += 1
                if self.auth_failures == 1:
                    self.log("the CURVE handshake with the learner failed: check --keys "
                             "(the learner's public key and this worker's key pair)")
            lost = True
        return lost

    def _receive(self) -> Message | None:
        assert self.sock is not None
        try:
            frames = recv(self.sock)
        except zmq.Again:
            return None
        try:
            msg = decode(frames, max_bytes=self.max_bytes)
        except ProtocolError as e:
            self.rejected += 1
            self.log(f"rejected a message from the learner: {e}")
            return None
        self.bytes_in += msg.nbytes
        return msg

    def try_send(self, msg: Message) -> bool:
        """Send ``msg`` unless the socket is in use now (another thread waits on it)."""
        if not self.lock.acquire(blocking=False):
            return False
        try:
            self.send(msg)
            return True
        finally:
            self.lock.release()

    def close(self) -> None:
        with self.lock:
            self._close()
        self.ctx.term()
