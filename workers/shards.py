"""A worker's side of a sharded learner (``--learner-shards K``, learner.shards): one
connection to each shard beyond the head, each gradient split by slice, the parameters put
together from every reply.

The gradient is clipped by its global norm here, over the whole vector, before it is split:
each shard then sees a slice whose norm is at most the clip, so its own clip changes nothing
and the step is the one a single learner would take. ``send`` and ``wait`` are the head
client's, so the worker's loop is the same with shards or without.
"""

from __future__ import annotations

import math
import os
import socket

import numpy as np

from a3c.losses import clip_scale
from a3c.wire.protocol import (
    GRADIENTS,
    HELLO,
    PARAMS,
    STOP,
    WELCOME,
    Message,
    ProtocolError,
    require,
)
from workers.client import LearnerClient


class ShardLinks:
    """The head's client and one client per shard, used as one."""

    def __init__(self, head: LearnerClient, welcome: Message, flat: np.ndarray,
                 max_grad_norm: float):
        """``flat``: the worker's flat parameter vector (written in place, by slice)."""
        body = welcome.body
        part, shards = body.get("part"), body.get("shards")
        if not (isinstance(part, list) and len(part) == 2 and isinstance(shards, list)
                and all(isinstance(s, list) and len(s) == 3 for s in shards)):
            raise ProtocolError("body", "a sharded welcome names part [lo, hi] and shards "
                                        "[[endpoint, lo, hi], ...]")
        self.head = head
        self.flat = flat
        self.max_grad_norm = max_grad_norm
        self.head_part = (int(part[0]), int(part[1]))
        self.parts = [(int(lo), int(hi)) for _, lo, hi in shards]
        bounds = [self.head_part, *self.parts]
        if bounds[0][0] != 0 or bounds[-1][1] != flat.size or any(
                a[1] != b[0] for a, b in zip(bounds, bounds[1:], strict=False)):
            raise ProtocolError("body", f"the shards' slices {bounds} do not cover the "
                                        f"{flat.size} parameters")
        self.clients = [LearnerClient(str(endpoint), head.identity,
                                      request_timeout=head.request_timeout,
                                      max_backoff=head.max_backoff, max_bytes=head.max_bytes,
                                      curve=head.curve, log=head.log)
                        for endpoint, _, _ in shards]
        self.versions = [0] * len(self.clients)
        self.pending: dict[int, list[int]] = {}

    def join(self, run_id: str, signature: str) -> bool:
        """Hello to every shard; its slice of the parameters loaded. False if one did not
        welcome us (the caller says hello to the head again)."""
        for i, client in enumerate(self.clients):
            client.run_id = run_id
            client.wire_dtype = self.head.wire_dtype
            reply = client.request(Message(HELLO, body={
                "host": socket.gethostname(), "pid": os.getpid(), "signature": signature}))
            if reply is None or reply.kind != WELCOME:
                detail = "no reply" if reply is None else reply.body.get("detail", reply.kind)
                self.head.log(f"learner shard {i + 1} at {client.address} did not welcome "
                              f"us ({detail})")
                return False
            self._load(i, reply)
        return True

    def _load(self, i: int, reply: Message) -> None:
        lo, hi = self.parts[i]
        if reply.tensors:
            require(reply, {"params": (hi - lo,)}, {"params": "float32"})
            self.flat[lo:hi] = reply.tensors["params"]
        self.versions[i] = reply.version

    def load_head(self, reply: Message) -> None:
        """The head's slice of the parameters, if a reply of the head carries it."""
        if reply.tensors:
            lo, hi = self.head_part
            require(reply, {"params": (hi - lo,)}, {"params": "float32"})
            self.flat[lo:hi] = reply.tensors["params"]

    def send(self, msg: Message, copy: bool = False) -> int:
        """Clip the gradient by its global norm, send each shard its slice; the head's
        sequence number (what ``wait`` takes)."""
        grad = msg.tensors["grad"]
        norm = math.sqrt(float(np.dot(grad, grad)))
        scale = clip_scale(norm, self.max_grad_norm)
        if scale != 1.0:
            grad = grad * np.float32(scale)
        lo, hi = self.head_part
        seq = self.head.send(Message(msg.kind, version=msg.version, body=msg.body,
                                     tensors={"grad": grad[lo:hi]}), copy=copy)
        self.pending[seq] = [
            client.send(Message(GRADIENTS, version=self.versions[i], body=msg.body,
                                tensors={"grad": grad[a:b]}), copy=copy)
            for i, (client, (a, b)) in enumerate(zip(self.clients, self.parts, strict=True))]
        return seq

    def wait(self, seq: int, timeout: float | None = None) -> Message | None:
        """The head's reply to payload ``seq``, every shard's slice of the parameters loaded;
        None if a reply was lost."""
        reply = self.head.wait(seq, timeout)
        seqs = self.pending.pop(seq, [])
        if reply is None or reply.kind == STOP:
            return reply
        for i, (client, s) in enumerate(zip(self.clients, seqs, strict=True)):
            got = client.wait(s, timeout)
            if got is None or got.kind != PARAMS:
                if got is not None:
                    self.head.log(f"learner shard {i + 1} answered {got.kind}: "
                                  f"{got.body.get('detail', '')}")
                return None
            self._load(i, got)
        if reply.kind != PARAMS:  # an evaluation share, a stop: the worker acts on it
            return reply
        self.load_head(reply)
        # the parameters are loaded: an acknowledgement with the head's version and counters
        return Message(PARAMS, run_id=reply.run_id, seq=reply.seq, version=reply.version,
                       body=reply.body)

    def close(self) -> None:
        for client in self.clients:
            client.close()
