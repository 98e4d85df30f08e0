"""The worker's connection to the learner: a DEALER with Lazy Pirate retries.

A request that gets no reply within the timeout closes the socket (LINGER 0), waits with a
capped exponential backoff and reconnects with the same identity, so a learner restarted
from a checkpoint is rejoined without restarting the worker.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import zmq

from a3c.protocol import STOP, Message, ProtocolError, decode
from a3c.transport import connect_dealer, recv, send


class LearnerClient:
    """Request/reply to one learner, tolerant of its absence."""

    def __init__(self, address: str, identity: str, *, request_timeout: float,
                 max_backoff: float, max_bytes: int, log: Callable[[str], None] | None = None):
        self.address = address
        self.identity = identity
        self.request_timeout = request_timeout
        self.max_backoff = max_backoff
        self.max_bytes = max_bytes
        self.log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.ctx = zmq.Context()
        self.sock: zmq.Socket | None = None
        self.seq = 0
        self.run_id = ""
        self.backoff = 0.0
        self.last_send = 0.0
        self.last_reply = time.monotonic()
        self.bytes_out = 0
        self.bytes_in = 0
        self.rejected = 0
        self.wait_s = 0.0
        self._connect()

    def _connect(self) -> None:
        self.sock = connect_dealer(self.ctx, self.address, self.identity.encode(),
                                   max_bytes=self.max_bytes)

    def reconnect(self) -> None:
        """Drop the socket and its queued messages, back off, connect again."""
        if self.sock is not None:
            self.sock.close(0)
        self.backoff = min(self.max_backoff, max(0.25, self.backoff * 2))
        self.log(f"no reply from learner at {self.address}; reconnecting in {self.backoff:.2f}s")
        time.sleep(self.backoff)
        self._connect()

    def send(self, msg: Message, copy: bool = False) -> int:
        """Stamp ``msg`` with this worker's identity, run id and a new sequence number; send.

        With ``copy=False`` the tensor buffers must stay untouched until the reply arrives.
        Returns the sequence number its reply will carry.
        """
        assert self.sock is not None
        self.seq += 1
        msg.seq = self.seq
        msg.worker_id = self.identity
        msg.run_id = self.run_id
        try:
            self.bytes_out += send(self.sock, msg, copy=copy)
        except zmq.Again:
            pass  # queue full: the learner is gone or swamped; the request will time out
        self.last_send = time.monotonic()
        return self.seq

    def request(self, msg: Message, timeout: float | None = None) -> Message | None:
        """Send ``msg`` and wait for its reply (or a STOP). None after a timeout (reconnected)."""
        return self.wait(self.send(msg), timeout)

    def wait(self, seq: int, timeout: float | None = None) -> Message | None:
        """The reply to request ``seq`` (or a STOP). None after a timeout (reconnected)."""
        start = time.monotonic()
        deadline = start + (timeout if timeout is not None else self.request_timeout)
        assert self.sock is not None
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.wait_s += time.monotonic() - start
                self.reconnect()
                return None
            if not self.sock.poll(int(remaining * 1000) + 1, zmq.POLLIN):
                continue
            reply = self._receive()
            if reply is not None and (reply.seq == seq or reply.kind == STOP):
                self.wait_s += time.monotonic() - start
                self.backoff = 0.0
                self.last_reply = time.monotonic()
                return reply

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

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close(0)
            self.sock = None
        self.ctx.term()
