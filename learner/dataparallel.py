"""Data-parallel learners (``--learners K``, ppo and impala): K learner processes that share
each update's rollouts and average their gradients with ``torch.distributed`` (gloo on the
CPU, nccl with ``--device cuda``, one GPU a rank), as RLlib's multi-learner and DD-PPO do.

Rank 0, the head, is the learner as ever: the workers, the barrier, counters, stop rules,
evaluation and the run folder. When it learns it cuts the rollouts by env column into K
shares (a column's GAE or V-trace needs only that column), sends each rank its share with the
update's settings, and every rank runs the same epochs of minibatch steps on its share: each
step's gradient, weighted by its valid samples, is summed over the ranks and divided by their
total (``all_reduce``), so every rank takes the same optimizer step on the gradient of the
union of their minibatches. The KL that may end the epochs early is reduced the same way, so
every rank stops at the same step. The head broadcasts its parameters (and running
statistics) with each update, its optimizer state once when the ranks join, so the ranks never
drift from it; the head's checkpoint is the run's.

The ranks' own traffic (gloo over TCP) is not encrypted or authenticated: keep
``--learners-bind`` on loopback or a trusted network. A rank that dies is a learner fault: the
head's next collective fails, the run stops without a final checkpoint, and resumes as any
run (with any K). The other ranks (``a3c rank``) exit when the head stops or is lost.
"""

from __future__ import annotations

import datetime
import re
from collections.abc import Callable
from functools import partial
from typing import Any

import msgpack
import numpy as np
import torch
import torch.distributed as dist

from a3c.config.algorithms import data_parallel
from a3c.config.schema import RankOptions
from a3c.config.settings import from_dict, nested
from a3c.errors import UserError
from a3c.nn.models import configure_torch
from envs import env_info
from learner.base import Batch, Rule, rule_for, say

PER_COLUMN = frozenset({"last_value", "h0", "c0", "last_obs"})  # [N, ...]; the rest [T, N, ...]
JOIN_TIMEOUT_S = 120.0
COLLECTIVE_TIMEOUT_S = 1800.0  # a rank waits this long for the next update (a dead peer's
# closed connection fails a collective at once)


class RankLost(Exception):
    """A collective failed: a learner rank (or the head) is gone."""


def _why(err: BaseException) -> str:
    """gloo's reason in a few words (its message is a source location and advice)."""
    text = str(err)
    found = re.search(r"(Connection (?:reset|closed|refused)[a-z ]*|[Tt]imed out)", text)
    if found:
        return "its connection closed" if "Connection" in found.group(1) else "timed out"
    first = text.splitlines()[0] if text else type(err).__name__
    return first[:120]


def _address(bind: str) -> tuple[str, int]:
    if not bind.startswith("tcp://") or ":" not in bind[6:]:
        raise UserError(f"--learners-bind {bind!r}: expected tcp://HOST:PORT")
    host, port = bind[6:].rsplit(":", 1)
    if not port.isdigit():
        raise UserError(f"--learners-bind {bind!r}: the port must be a number here (launch "
                        "chooses a free one)")
    return host, int(port)


class Group:
    """One rank's handle on the learners' process group."""

    def __init__(self, rank: int, world: int, device: torch.device):
        self.rank, self.world, self.device = rank, world, device
        self.stopped = False
        self.store: Any = None  # rank 0: the rendezvous, kept alive while the group lives

    def _call(self, what: str, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except (RuntimeError, ValueError) as e:  # gloo: a closed connection, a timeout
            raise RankLost(f"a learner rank is gone ({_why(e)} in {what})") from e

    def _on(self, t: torch.Tensor) -> torch.Tensor:
        return t.to(self.device) if dist.get_backend() == "nccl" else t.cpu()

    def send_header(self, header: dict[str, Any]) -> None:
        raw = msgpack.packb(header, use_bin_type=True)
        size = torch.tensor([len(raw)], dtype=torch.int64)
        self._call("header", lambda: dist.broadcast(self._on(size), 0))
        data = torch.frombuffer(bytearray(raw), dtype=torch.uint8)
        self._call("header", lambda: dist.broadcast(self._on(data), 0))

    def receive_header(self) -> dict[str, Any]:
        size = self._on(torch.zeros(1, dtype=torch.int64))
        self._call("header", lambda: dist.broadcast(size, 0))
        data = self._on(torch.zeros(int(size.item()), dtype=torch.uint8))
        self._call("header", lambda: dist.broadcast(data, 0))
        out = msgpack.unpackb(data.cpu().numpy().tobytes(), raw=False, max_bin_len=1 << 20)
        assert isinstance(out, dict)
        return out

    def broadcast(self, tensors: list[torch.Tensor]) -> None:
        """Rank 0's ``tensors`` into every rank's (in place, same order and shapes)."""
        for t in tensors:
            buf = self._on(t.detach())
            self._call("state", partial(dist.broadcast, buf, 0))
            if buf.data_ptr() != t.data_ptr():
                with torch.no_grad():
                    t.copy_(buf)

    def share(self, batch: Batch, header: dict[str, Any]) -> Batch:
        """Rank 0: cut ``batch`` by env column, send each rank its share after ``header``
        (with each share's shapes); rank 0's own share."""
        n = next(v.shape[0 if k in PER_COLUMN else 1] for k, v in batch.items())
        cuts = [n * r // self.world for r in range(self.world + 1)]
        shares = [{k: v[cuts[r]:cuts[r + 1]] if k in PER_COLUMN else v[:, cuts[r]:cuts[r + 1]]
                   for k, v in batch.items()} for r in range(self.world)]
        header = {**header, "shapes": [{k: [v.dtype.str, list(v.shape)] for k, v in s.items()}
                                       for s in shares]}
        self.send_header(header)
        for r in range(1, self.world):
            for key in sorted(shares[r]):
                t = torch.from_numpy(np.ascontiguousarray(shares[r][key]))
                if t.numel():
                    self._call("send", partial(dist.send, self._on(t), r))
        return shares[0]

    def receive_share(self, header: dict[str, Any]) -> Batch:
        """A rank's share of the update ``header`` announced."""
        out: Batch = {}
        for key, (dtype, shape) in sorted(header["shapes"][self.rank].items()):
            t = torch.from_numpy(np.zeros(shape, dtype=np.dtype(dtype)))
            if t.numel():
                buf = self._on(t)
                self._call("recv", partial(dist.recv, buf, 0))
                t = buf.cpu()
            out[key] = t.numpy()
        return out

    def reduce_gradient(self, grad: torch.Tensor, weight: float,
                        extras: list[float]) -> tuple[float, list[float]]:
        """Sum ``grad * weight`` and ``weight`` (and ``extras``) over the ranks; ``grad``
        becomes the weighted mean. The total weight and the summed extras. The gradient is
        reduced where it lies (no packed copy: two collectives, the second a few numbers)."""
        with torch.no_grad():
            grad.mul_(weight)
            buf = self._on(grad)
            self._call("all_reduce", partial(dist.all_reduce, buf))
            tail = self._on(torch.tensor([weight, *extras], dtype=torch.float64))
            self._call("all_reduce", partial(dist.all_reduce, tail))
            if buf.data_ptr() != grad.data_ptr():
                grad.copy_(buf)
            total = float(tail[0].item())
            sums = [float(x) for x in tail[1:].tolist()]
            if total > 0:
                grad.div_(total)
        return total, sums

    def sync(self, rule: Rule, optimizer: bool = False) -> None:
        """Rank 0's parameters and buffers (and optimizer state) into every rank."""
        tensors = [rule.flat.data, *(b for _, b in rule.model.named_buffers())]
        if optimizer:
            state = rule.optimizer.state_dict()
            tensors += [v for _, v in sorted(state.items()) if isinstance(v, torch.Tensor)]
        self.broadcast(tensors)

    def stop(self) -> None:
        """Rank 0: the run is over; every rank exits (once)."""
        if self.stopped:
            return
        self.stopped = True
        try:
            self.send_header({"op": "stop"})
        except RankLost:
            pass

    def close(self) -> None:
        try:
            dist.destroy_process_group()
        except (RuntimeError, ValueError, AssertionError):
            pass


def head_group(opts: Any, cfg: Any, signature: str, rule: Rule,
               log: Callable[[str], None]) -> Group:
    """Rank 0: host the rendezvous at --learners-bind, hand the ranks the run's config, wait
    for all of them to join."""
    data_parallel(cfg.algo)
    host, port = _address(opts.learners_bind)
    world = opts.learners
    try:
        store = dist.TCPStore(host, port, world, is_master=True,
                              timeout=datetime.timedelta(seconds=JOIN_TIMEOUT_S),
                              wait_for_workers=False)
    except (RuntimeError, OSError) as e:
        raise UserError(f"--learners-bind {opts.learners_bind}: cannot listen there "
                        f"({str(e).splitlines()[0]})") from None
    store.set("config", msgpack.packb({"config": nested(cfg), "signature": signature,
                                       "world": world, "device": opts.device},
                                      use_bin_type=True))
    log(f"waiting for {world - 1} learner ranks at {opts.learners_bind}")
    backend = "nccl" if rule.device.type == "cuda" else "gloo"
    try:
        dist.init_process_group(backend, store=store, rank=0, world_size=world,
                                timeout=datetime.timedelta(seconds=COLLECTIVE_TIMEOUT_S))
    except (RuntimeError, ValueError) as e:
        raise UserError(f"--learners {world}: the learner ranks did not all join within "
                        f"{JOIN_TIMEOUT_S:.0f}s ({str(e).splitlines()[0]}); start them with "
                        f"a3c rank --connect {opts.learners_bind} --rank R") from None
    group = Group(0, world, rule.device)
    group.store = store
    group.sync(rule, optimizer=True)
    log(f"{world - 1} learner ranks joined ({backend})")
    return group


def run_rank(opts: RankOptions) -> int:
    """A learner rank 1 .. K-1: join the head's rendezvous, then learn on every share it is
    sent until the head says stop (0) or is lost (1)."""
    configure_torch()
    host, port = _address(opts.connect)
    name = f"rank {opts.rank}"
    try:
        store = dist.TCPStore(host, port, is_master=False,
                              timeout=datetime.timedelta(seconds=JOIN_TIMEOUT_S))
        raw = store.get("config")
    except (RuntimeError, OSError) as e:
        raise UserError(f"no head learner's rendezvous at {opts.connect} "
                        f"({str(e).splitlines()[0]})") from None
    given = msgpack.unpackb(raw, raw=False)
    cfg = from_dict(given["config"])
    world = int(given["world"])
    if not 0 < opts.rank < world:
        raise UserError(f"--rank {opts.rank}: this run's ranks are 1 .. {world - 1}")
    info = env_info(cfg.env, cfg.env_kwargs)
    device = torch.device("cpu")
    if str(given.get("device", "cpu")).startswith("cuda") and torch.cuda.is_available():
        device = torch.device("cuda", opts.rank % torch.cuda.device_count())
    rule, signature = rule_for(cfg, info, device)
    if signature != given["signature"]:
        raise UserError(f"this rank builds model {signature} but the head has "
                        f"{given['signature']}: are both running the same version?")
    try:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo", store=store,
                                rank=opts.rank, world_size=world,
                                timeout=datetime.timedelta(seconds=COLLECTIVE_TIMEOUT_S))
    except (RuntimeError, ValueError) as e:
        raise UserError(f"rank {opts.rank} could not join the head at {opts.connect} "
                        f"({_why(e)}): is another rank {opts.rank} there already?") from None
    group = Group(opts.rank, world, device)
    rule.group = group
    if hasattr(rule, "rng"):  # each rank draws its own minibatches
        rule.rng = np.random.default_rng(cfg.seed + 7919 * opts.rank)
    try:
        group.sync(rule, optimizer=True)
        say(f"{name}: joined ({cfg.algo} on {cfg.env}, {rule.flat.numel:,} parameters, "
             f"{world} learners)")
        updates = 0
        while True:
            header = group.receive_header()
            if header.get("op") == "stop":
                say(f"{name}: the head says stop after {updates} updates")
                return 0
            share = group.receive_share(header)  # the order rank 0 sends them in (share)
            group.sync(rule)
            rule.learn_share(share, header)
            updates += 1
    except RankLost as e:
        say(f"{name}: error: {e}; this rank stops")
        return 1
    finally:
        group.close()
