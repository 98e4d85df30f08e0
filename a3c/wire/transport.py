"""Socket helpers shared by the learner and the workers: addresses, creation, options, send,
receive.

Every socket closes with LINGER 0 so that a process never hangs on exit waiting to flush,
and every receive is preceded by a poll with a timeout (see the callers).
"""

from __future__ import annotations

import errno
import secrets
import socket
from typing import Any

import zmq

from a3c.errors import UserError
from a3c.wire.keys import ClientKeys, ServerKeys
from a3c.wire.protocol import Message, encode

# Messages queued per peer (ZeroMQ's high-water marks are per connection). A worker has at most
# a request and a heartbeat in flight, so a small bound costs nothing and caps the memory a
# flooding peer can pin to HIGH_WATER_MARK x the message size limit.
HIGH_WATER_MARK = 16


def check_address(address: str, what: str) -> None:
    """Accept tcp://host:port (port may be '*' when binding) and ipc:// addresses."""
    if address.startswith("ipc://") and len(address) > 6:
        return
    if not address.startswith("tcp://") or ":" not in address[6:]:
        raise UserError(f"{what} must look like tcp://HOST:PORT, got {address!r}")
    port = address.rsplit(":", 1)[1]
    if port != "*" and not (port.isdigit() and 0 < int(port) < 65536):
        raise UserError(f"{what} has a bad port {port!r} (1-65535)")


def is_loopback(address: str) -> bool:
    """True when a tcp:// address names the loopback interface (or for ipc://)."""
    if address.startswith("ipc://"):
        return True
    host = address[6:].rsplit(":", 1)[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


def connect_address(bind: str, wildcard: str | None = None) -> str:
    """Where peers reach a socket bound at ``bind``: a wildcard host becomes ``wildcard``
    (the address it is reached at from elsewhere), else this host's loopback."""
    if bind.startswith("ipc://"):
        return bind
    host, port = bind[6:].rsplit(":", 1)
    if host in ("*", "0.0.0.0", "[::]", "::"):
        host = wildcard or "127.0.0.1"
    return f"tcp://{host}:{port}"


def check_bindable(address: str) -> None:
    """A UserError, in one line, when a tcp:// address cannot be bound now (its port taken):
    checked before a learner (and its workers) start, so a busy --bind fails at once."""
    if not address.startswith("tcp://"):
        return
    host, port = address[6:].rsplit(":", 1)
    if port == "*":
        return
    host = host.strip("[]")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    if host == "*":
        host = "::" if family == socket.AF_INET6 else "0.0.0.0"
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as ZeroMQ binds
        try:
            s.bind((host, int(port)))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise UserError(f"address {address} is already in use (another learner?); "
                                "pass --bind with a free port, or leave --bind out and launch "
                                "picks one") from None
            raise UserError(f"cannot bind {address}: {e.strerror}") from None


def _socket(ctx: zmq.Context, kind: int, max_bytes: int) -> zmq.Socket:
    """A socket that never lingers on close, drops oversized messages, and bounds its queues."""
    sock = ctx.socket(kind)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.MAXMSGSIZE, max_bytes)
    sock.setsockopt(zmq.RCVHWM, HIGH_WATER_MARK)
    sock.setsockopt(zmq.SNDHWM, HIGH_WATER_MARK)
    return sock


def bind_router(ctx: zmq.Context, address: str, *, max_bytes: int,
                curve: ServerKeys | None = None) -> tuple[zmq.Socket, str]:
    """A ROUTER bound to ``address`` (a CURVE server with ``curve``); the endpoint bound."""
    sock = _socket(ctx, zmq.ROUTER, max_bytes)
    if curve is not None:
        sock.curve_secretkey = curve.secret
        sock.curve_publickey = curve.public
        sock.curve_server = True
    # No handover: a second connection with a live routing id is refused by ZeroMQ itself (a
    # worker's reconnect uses a new one, see routing_id), and ZMTP heartbeats close
    # connections whose peer vanished without a FIN (a lost host), which the learner's socket
    # monitor reports at once.
    sock.setsockopt(zmq.ROUTER_HANDOVER, 0)
    sock.setsockopt(zmq.HEARTBEAT_IVL, 2000)
    sock.setsockopt(zmq.HEARTBEAT_TIMEOUT, 10000)
    # Sending to a peer that is gone raises instead of dropping silently, so it can be counted.
    sock.setsockopt(zmq.ROUTER_MANDATORY, 1)
    try:
        sock.bind(address)
    except zmq.ZMQError as e:
        sock.close(0)
        if e.errno == zmq.EADDRINUSE:
            raise UserError(f"address {address} is already in use (another learner?); "
                            f"pass --bind with a free port") from None
        raise UserError(f"cannot bind {address}: {e.strerror}") from None
    endpoint = sock.getsockopt(zmq.LAST_ENDPOINT)
    return sock, endpoint.decode() if isinstance(endpoint, bytes) else str(endpoint)


def connect_dealer(ctx: zmq.Context, address: str, identity: bytes, *, max_bytes: int,
                   curve: ClientKeys | None = None) -> zmq.Socket:
    """A DEALER with routing id ``identity`` connected to ``address`` (connects lazily)."""
    sock = _socket(ctx, zmq.DEALER, max_bytes)
    sock.setsockopt(zmq.IDENTITY, identity)
    if curve is not None:
        sock.curve_secretkey = curve.secret
        sock.curve_publickey = curve.public
        sock.curve_serverkey = curve.server_public
    try:
        sock.connect(address)
    except zmq.ZMQError as e:
        sock.close(0)
        raise UserError(f"cannot connect to {address}: {e.strerror}") from None
    return sock


def routing_id(name: str) -> bytes:
    """A worker connection's routing id: its name and a token nobody can guess."""
    return f"{name}~{secrets.token_hex(8)}".encode()


def name_of(routing: bytes) -> str:
    """The worker name in a routing id (what logs and status show, never the token)."""
    return routing.decode(errors="replace").rsplit("~", 1)[0][:80]


def send(sock: zmq.Socket, msg: Message, identity: bytes | None = None,
         copy: bool = False, wire_dtype: str = "float32") -> int:
    """Send ``msg`` (to ``identity`` on a ROUTER); returns the bytes sent."""
    frames: list[Any] = encode(msg, wire_dtype)
    if identity is not None:
        frames.insert(0, identity)
    sock.send_multipart(frames, copy=copy, flags=zmq.NOBLOCK)
    return sum(memoryview(f).nbytes for f in frames)


def recv(sock: zmq.Socket) -> list[zmq.Frame]:
    """Receive one multipart message without copying (raises zmq.Again when none is ready)."""
    return sock.recv_multipart(copy=False, flags=zmq.NOBLOCK)
