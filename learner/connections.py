"""What the learner's socket loop knows of connections, apart from the workers on them: how
often each may say hello, and what the ROUTER's socket monitor reports (closed connections,
failed CURVE handshakes)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import zmq
from zmq.utils.monitor import recv_monitor_message

from a3c.wire.protocol import ProtocolError

# hellos: one per connection per HELLO_GAP_S, and a bucket of HELLO_BURST welcomes refilled at
# HELLO_RATE a second for all connections together; beyond them a hello gets a short 'busy'
# error, not a welcome with the parameters
HELLO_GAP_S = 0.5
HELLO_RATE = 20.0
HELLO_BURST = 64.0
MONITORED = (zmq.EVENT_DISCONNECTED | zmq.EVENT_HANDSHAKE_FAILED_AUTH
             | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL)
HANDSHAKE_LOG_S = 60.0


class HelloPacer:
    """Welcomes carry the whole model: a peer that says hello in a loop, or many at once,
    must not make the learner send them faster than it can."""

    def __init__(self, max_peers: int):
        self.max_peers = max_peers
        self.last: dict[bytes, float] = {}
        self.tokens, self.refilled = HELLO_BURST, time.monotonic()

    def admit(self, identity: bytes) -> None:
        """ProtocolError 'busy' for a hello too soon after this connection's last one, or
        beyond the welcomes all connections may get now."""
        now = time.monotonic()
        if now - self.last.get(identity, -math.inf) < HELLO_GAP_S:
            raise ProtocolError("busy", f"one hello per {HELLO_GAP_S}s per connection")
        self.tokens = min(HELLO_BURST, self.tokens + (now - self.refilled) * HELLO_RATE)
        self.refilled = now
        if self.tokens < 1.0:
            raise ProtocolError("busy", "too many hellos now; try again in a second")
        self.tokens -= 1.0
        self.last[identity] = now
        if len(self.last) > 4 * self.max_peers:  # bounded memory
            self.last = {i: t for i, t in self.last.items() if now - t < HELLO_GAP_S}

    def forget(self, identity: bytes) -> None:
        self.last.pop(identity, None)


class ConnectionMonitor:
    """The ROUTER's socket monitor: a closed connection is handed to ``on_closed`` at once (a
    synchronous step goes on without its workers); a failed handshake is counted by
    ``on_failed`` and logged at most once a minute. ``closing`` holds the connections of
    workers told to stop that are still open."""

    def __init__(self, sock: zmq.Socket, on_closed: Callable[[int], None],
                 on_failed: Callable[[], int], log: Callable[[str], None]):
        self.sock = sock
        self.on_closed = on_closed
        self.on_failed = on_failed
        self.log = log
        self.socket: zmq.Socket | None = sock.get_monitor_socket(MONITORED)
        self.closing: set[int] = set()
        self.logged = 0.0

    def watch(self) -> None:
        """Handle the events that have arrived."""
        while self.socket is not None and self.socket.poll(0):
            event = recv_monitor_message(self.socket)
            if event["event"] == zmq.EVENT_DISCONNECTED:
                self.closing.discard(int(event["value"]))
                self.on_closed(int(event["value"]))
                continue
            failed = self.on_failed()
            now = time.monotonic()
            if now - self.logged >= HANDSHAKE_LOG_S:
                self.logged = now
                self.log(f"a connection failed its handshake (a client without an allowlisted "
                         f"CURVE key?); {failed} so far")

    def settled(self) -> bool:
        """Every connection told to stop has closed (always False without a monitor: nothing
        would say so)."""
        return self.socket is not None and not self.closing

    def close(self) -> None:
        """Stop the monitor (before the socket and its context close)."""
        if self.socket is not None:
            self.sock.disable_monitor()
            self.socket.close(0)
            self.socket = None
