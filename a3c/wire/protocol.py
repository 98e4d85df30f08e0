"""The wire protocol: message kinds, the protocol version, encode and validating decode.

A message is a multipart frame list. Frame 0 is a msgpack header; frames 1..n are raw tensor
buffers described by the header (name, dtype, shape). Receivers build arrays with
``np.frombuffer`` over the received frames, so nothing is copied and nothing is pickled.

Header keys (short, because they travel with every message):
    p  protocol version        k  kind           r  run id        w  worker id
    s  sequence number         v  parameter version               b  body (a msgpack map)
    t  [[name, dtype, shape], ...] for frames 1..n
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, TypeGuard

import msgpack
import numpy as np

PROTOCOL_VERSION = 1

HELLO = "hello"  # worker -> learner: I am here (body: host, pid, model signature if known)
WELCOME = "welcome"  # learner -> worker: run id, config, signature, slot; tensor: params
GRADIENTS = "gradients"  # worker -> learner: flat gradient at version v; body: stats
ROLLOUT = "rollout"  # worker -> learner: trajectories (PPO)
TRANSITIONS = "transitions"  # worker -> learner: transition batches (DQN, tabular Q)
PARAMS = "params"  # learner -> worker: flat parameters at version v
HEARTBEAT = "heartbeat"  # worker -> learner: still alive; body: stats
STATS = "stats"  # worker -> learner: episodes and counters only
ERROR = "error"  # either way: body {"reason": code, "detail": text}
STOP = "stop"  # learner -> worker: the run is over (body: why)
EVAL = "eval"  # learner -> worker, answering a payload: evaluate these parameters (body: id,
#               episodes, seed, greedy; tensor: params)
EVALUATED = "evaluated"  # worker -> learner: the returns and lengths of those episodes
SHARD = "shard"  # a learner shard <-> its head (body "op": join, welcome, state, ack, stop)

KINDS = frozenset({HELLO, WELCOME, GRADIENTS, ROLLOUT, TRANSITIONS, PARAMS, HEARTBEAT, STATS,
                   ERROR, STOP, EVAL, EVALUATED, SHARD})

DTYPES = frozenset({"float32", "float16", "bfloat16", "float64", "uint8", "int8", "int32",
                    "int64", "bool"})
FLOAT_DTYPES = frozenset({"float32", "float16", "bfloat16", "float64"})

# --wire-dtype: gradients and parameters may travel as float16 or bfloat16; receivers get
# float32 (the model and optimizer stay float32). numpy has no bfloat16: it travels as the
# upper 16 bits of float32, rounded to nearest even.
WIRE_DTYPES = ("float32", "float16", "bfloat16")
WIRE_CAST = frozenset({"grad", "params"})
FLOAT16_MAX = float(np.finfo(np.float16).max)


def to_wire(arr: np.ndarray, dtype: str) -> tuple[np.ndarray, str]:
    """A float32 array as it travels in ``dtype``: (buffer array, dtype label). torch casts
    (vectorized; numpy's float16 conversion is scalar code, 3-6x slower on a Pong model), with
    the same round-to-nearest-even bits."""
    if dtype in ("float16", "bfloat16"):
        import torch  # start-up cost: torch, only for a float16 or bfloat16 wire

        t = torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float32))
        if dtype == "float16":
            return t.clamp(-FLOAT16_MAX, FLOAT16_MAX).to(torch.float16).numpy(), "float16"
        return t.to(torch.bfloat16).view(torch.int16).numpy().view(np.uint16), "bfloat16"
    return arr, arr.dtype.name


# A tensor over a received (read-only) frame is only ever read (a cast here, the learner's
# optimizer step): torch's warning that it cannot mark such a tensor read-only is said of what
# is meant. One filter for that message, installed once: warnings.catch_warnings() is not
# thread-safe, and the learner decodes on a thread of its own.
warnings.filterwarnings("ignore", message="The given NumPy array is not writable",
                        category=UserWarning)


def _read_only_tensor(raw: np.ndarray) -> Any:
    """A tensor over a received (read-only) buffer, only ever read."""

    import torch  # start-up cost: torch, only for a float16 or bfloat16 wire

    return torch.from_numpy(np.ascontiguousarray(raw))


def from_bfloat16(raw: np.ndarray) -> np.ndarray:
    """uint16 bfloat16 bits to float32."""
    import torch  # start-up cost: torch, only for a float16 or bfloat16 wire

    return _read_only_tensor(raw.view(np.int16)).view(torch.bfloat16).float().numpy()


def from_float16(raw: np.ndarray) -> np.ndarray:
    """float16 to float32."""
    return _read_only_tensor(raw).float().numpy()

MAX_HEADER_BYTES = 1 << 20
MAX_TENSORS = 64
MAX_DIMS = 8
DEFAULT_MAX_BYTES = 256 << 20

# Rejection reasons: each is a counter on the learner (transport/rejected_<reason>).
REASONS = ("frames", "too_large", "msgpack", "header", "version", "kind", "dtype", "size",
           "shape", "nonfinite", "run_id", "unknown_worker", "signature", "body", "unexpected",
           "full", "counts", "identity", "busy")


class ProtocolError(Exception):
    """A message that must be rejected; ``reason`` is one of REASONS."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass
class Message:
    """One decoded (or to-be-encoded) message."""

    kind: str
    run_id: str = ""
    worker_id: str = ""
    seq: int = 0
    version: int = 0
    body: dict[str, Any] = field(default_factory=dict)
    tensors: dict[str, np.ndarray] = field(default_factory=dict)
    nbytes: int = 0
    norms: dict[str, float] = field(default_factory=dict)  # decoded flat vectors' L2 norms


def encode(msg: Message, wire_dtype: str = "float32") -> list[Any]:
    """Frames for ``msg``: the packed header, then each tensor's buffer (not copied, unless
    ``wire_dtype`` narrows the float32 gradients or parameters)."""
    specs = []
    buffers = []
    for name, arr in msg.tensors.items():
        arr = np.ascontiguousarray(arr)
        label = arr.dtype.name
        if name in WIRE_CAST and label == "float32" and wire_dtype != "float32":
            arr, label = to_wire(arr, wire_dtype)
        specs.append([name, label, list(arr.shape)])
        buffers.append(arr.data.cast("B") if arr.nbytes else b"")
    header = {"p": PROTOCOL_VERSION, "k": msg.kind, "r": msg.run_id, "w": msg.worker_id,
              "s": msg.seq, "v": msg.version, "b": msg.body, "t": specs}
    return [msgpack.packb(header, use_bin_type=True), *buffers]


def _buffer(frame: Any) -> memoryview:
    """The bytes of a received frame (zmq.Frame or bytes-like) without copying."""
    buf = getattr(frame, "buffer", frame)
    return memoryview(buf)


def decode(frames: Sequence[Any], *, max_bytes: int = DEFAULT_MAX_BYTES,
           kinds: frozenset[str] = KINDS) -> Message:
    """Validate and decode ``frames``; raise ProtocolError with a reason on anything off.

    Checks: frame count, total size, msgpack header (with size limits), its fields and types,
    protocol version, kind, and for each tensor: dtype allowlist, shape, byte size equal to
    dtype x shape, finite values (for a flat float32 gradient or parameter vector, by the
    sum of squares that also gives ``Message.norms``). Shapes against the model and the run id
    are checked by the receiver, which knows them (see ``require``).
    """
    if not frames:
        raise ProtocolError("frames", "empty message")
    views = [_buffer(f) for f in frames]
    total = sum(v.nbytes for v in views)
    if total > max_bytes:
        raise ProtocolError("too_large", f"{total} bytes exceeds the limit of {max_bytes}")
    if views[0].nbytes > MAX_HEADER_BYTES:
        raise ProtocolError("too_large", f"header of {views[0].nbytes} bytes")
    limit = views[0].nbytes
    try:
        header = msgpack.unpackb(views[0], raw=False, strict_map_key=True, max_str_len=limit,
                                 max_bin_len=limit, max_array_len=limit, max_map_len=limit,
                                 max_ext_len=0)
    except Exception as e:  # msgpack raises several unrelated types on garbage
        raise ProtocolError("msgpack",
                            f"header is not valid msgpack ({type(e).__name__})") from None
    if not isinstance(header, dict):
        raise ProtocolError("header", "header is not a map")
    version = header.get("p")
    if not isinstance(version, int) or isinstance(version, bool):
        raise ProtocolError("header", "missing protocol version")
    if version != PROTOCOL_VERSION:
        raise ProtocolError("version", f"protocol {version}, expected {PROTOCOL_VERSION}")
    kind = header.get("k")
    if not isinstance(kind, str) or kind not in kinds:
        raise ProtocolError("kind", f"unknown kind {kind!r}")
    run_id, worker_id = header.get("r"), header.get("w")
    seq, pver = header.get("s"), header.get("v")
    body = header.get("b", {})
    specs = header.get("t", [])
    if not isinstance(run_id, str) or not isinstance(worker_id, str):
        raise ProtocolError("header", "run id and worker id must be strings")
    if not (_is_int(seq) and _is_int(pver) and seq >= 0 and pver >= 0):
        raise ProtocolError("header", "sequence number and version must be non-negative integers")
    if not isinstance(body, dict) or not isinstance(specs, list):
        raise ProtocolError("header", "body must be a map and tensor specs a list")
    if len(specs) > MAX_TENSORS:
        raise ProtocolError("header", f"{len(specs)} tensors (at most {MAX_TENSORS})")
    if len(specs) != len(views) - 1:
        raise ProtocolError("frames", f"header names {len(specs)} tensors, got {len(views) - 1}")
    tensors = {}
    norms: dict[str, float] = {}
    for spec, view in zip(specs, views[1:], strict=True):
        name, arr = _tensor(spec, view, norms)
        if name in tensors:
            raise ProtocolError("header", f"tensor {name!r} twice")
        tensors[name] = arr
    return Message(kind=kind, run_id=run_id, worker_id=worker_id, seq=seq, version=pver,
                   body=body, tensors=tensors, nbytes=total, norms=norms)


def _is_int(x: Any) -> TypeGuard[int]:
    return isinstance(x, int) and not isinstance(x, bool)


def _tensor(spec: Any, view: memoryview, norms: dict[str, float]) -> tuple[str, np.ndarray]:
    if not (isinstance(spec, list) and len(spec) == 3):
        raise ProtocolError("header", "tensor spec must be [name, dtype, shape]")
    name, dtype, shape = spec
    if not isinstance(name, str) or not isinstance(shape, list):
        raise ProtocolError("header", "tensor name must be a string and shape a list")
    if not isinstance(dtype, str) or dtype not in DTYPES:
        raise ProtocolError("dtype", f"dtype {dtype!r} of {name!r} is not allowed")
    if len(shape) > MAX_DIMS or not all(_is_int(d) and d >= 0 for d in shape):
        raise ProtocolError("shape", f"bad shape {shape!r} for {name!r}")
    itemsize = 2 if dtype == "bfloat16" else np.dtype(dtype).itemsize
    expected = math.prod(shape) * itemsize
    if expected != view.nbytes:
        raise ProtocolError("size", f"{name!r}: {view.nbytes} bytes for {dtype}{shape}, "
                                    f"expected {expected}")
    if dtype == "bfloat16":
        arr = from_bfloat16(np.frombuffer(view, dtype=np.uint16)).reshape(shape)
    else:
        arr = np.frombuffer(view, dtype=dtype).reshape(shape)
        if name in WIRE_CAST and dtype == "float16":
            arr = from_float16(arr)
    if dtype in FLOAT_DTYPES and arr.size:
        if name in WIRE_CAST and arr.ndim == 1 and arr.dtype == np.float32:
            # a flat gradient or parameter vector: one pass for the check and the norm the
            # learner clips with (a sum of squares is finite only if every value is)
            with np.errstate(over="ignore", invalid="ignore"):
                sq = float(np.dot(arr, arr))
            if not math.isfinite(sq):
                raise ProtocolError("nonfinite", f"{name!r} holds NaN or Inf (or values whose "
                                                 "squares overflow float32)")
            norms[name] = math.sqrt(sq)
        elif not np.isfinite(arr).all():
            raise ProtocolError("nonfinite", f"{name!r} holds NaN or Inf")
    return name, arr


def require(msg: Message, shapes: Mapping[str, tuple[int, ...]],
            dtypes: Mapping[str, str] | None = None) -> None:
    """Check that ``msg`` carries exactly the named tensors with these shapes (and dtypes)."""
    if set(msg.tensors) != set(shapes):
        raise ProtocolError("shape", f"{msg.kind} carries {sorted(msg.tensors)}, "
                                     f"expected {sorted(shapes)}")
    for name, shape in shapes.items():
        arr = msg.tensors[name]
        if tuple(arr.shape) != tuple(shape):
            raise ProtocolError("shape", f"{name!r} has shape {tuple(arr.shape)}, "
                                         f"expected {tuple(shape)}")
        if dtypes and name in dtypes and arr.dtype.name != dtypes[name]:
            raise ProtocolError("dtype", f"{name!r} is {arr.dtype.name}, expected {dtypes[name]}")


def error_message(reason: str, detail: str, *, run_id: str = "", seq: int = 0) -> Message:
    """An error reply a human can read."""
    return Message(kind=ERROR, run_id=run_id, seq=seq, body={"reason": reason, "detail": detail})


MAX_EPISODES_PER_MESSAGE = 100_000
MAX_FAULTS_PER_MESSAGE = 64  # distinct (env, why) pairs one report carries
MAX_FAULT_CHARS = 500


class Episode(NamedTuple):
    """One finished episode: its return, its length and, where the env says so, whether it
    succeeded (``info["is_success"]`` at its last step, the key gymnasium-robotics and
    stable-baselines3 use; None where the env has no such key)."""

    ret: float
    length: int
    success: bool | None = None

    def to_wire(self) -> list[Any]:
        """[return, length] or, with a success flag, [return, length, success]."""
        head = [self.ret, self.length]
        return head if self.success is None else [*head, self.success]


def parse_episode(ep: Any) -> Episode:
    """An episode from the wire: [return, length] or [return, length, success]."""
    if not (isinstance(ep, list) and len(ep) in (2, 3) and _finite_number(ep[0])
            and _is_int(ep[1]) and ep[1] >= 0 and (len(ep) == 2 or isinstance(ep[2], bool))):
        raise ProtocolError("body", f"bad episode {ep!r}")
    return Episode(float(ep[0]), int(ep[1]), ep[2] if len(ep) == 3 else None)


def success_rate(episodes: Sequence[Episode]) -> float | None:
    """The share of the episodes that report success among those that report it at all;
    None when none does."""
    known = [e.success for e in episodes if e.success is not None]
    return sum(known) / len(known) if known else None


@dataclass
class Stats:
    """What a worker reports with its payloads: env steps since its last report, finished
    episodes, its own steps per second, the seconds it spent waiting on the wire since its
    last report, and loss terms by name."""

    steps: int = 0
    episodes: list[Episode] = field(default_factory=list)
    sps: float = 0.0
    wait_s: float = 0.0
    losses: dict[str, float] = field(default_factory=dict)
    # env faults since the last report (envs.wrappers.EnvGuard): (env index, why, count)
    env_errors: list[tuple[int, str, int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.episodes = [Episode(*e) for e in self.episodes]  # (return, length) tuples too

    def to_body(self) -> dict[str, Any]:
        body = {"steps": self.steps, "episodes": [e.to_wire() for e in self.episodes],
                "sps": self.sps, "wait_s": self.wait_s, "losses": self.losses}
        if self.env_errors:
            body["env_errors"] = [list(e) for e in self.env_errors[:MAX_FAULTS_PER_MESSAGE]]
        return body


def parse_stats(body: Mapping[str, Any]) -> Stats:
    """Validate the stats part of a worker's body (absent keys mean nothing to report)."""
    steps = body.get("steps", 0)
    sps = body.get("sps", 0.0)
    wait_s = body.get("wait_s", 0.0)
    episodes = body.get("episodes", [])
    losses = body.get("losses", {})
    if not _is_int(steps) or steps < 0 or steps > 1 << 40:
        raise ProtocolError("body", f"bad step count {steps!r}")
    if not _finite_number(sps) or sps < 0:
        raise ProtocolError("body", f"bad sps {sps!r}")
    if not _finite_number(wait_s) or wait_s < 0:
        raise ProtocolError("body", f"bad wait_s {wait_s!r}")
    if not isinstance(episodes, list) or len(episodes) > MAX_EPISODES_PER_MESSAGE:
        raise ProtocolError("body", "episodes must be a list of [return, length(, success)]")
    parsed = [parse_episode(ep) for ep in episodes]
    if not isinstance(losses, dict) or len(losses) > 64 or not all(
            isinstance(k, str) and _finite_number(v) for k, v in losses.items()):
        raise ProtocolError("body", "losses must map names to finite numbers")
    return Stats(steps=steps, episodes=parsed, sps=float(sps), wait_s=float(wait_s),
                 losses={k: float(v) for k, v in losses.items()},
                 env_errors=parse_faults(body.get("env_errors", [])))


def parse_faults(faults: Any) -> list[tuple[int, str, int]]:
    """A report's env faults: a list of [env index, why, count]."""
    if not isinstance(faults, list) or len(faults) > MAX_FAULTS_PER_MESSAGE or not all(
            isinstance(f, list) and len(f) == 3 and _is_int(f[0]) and 0 <= f[0] < 1 << 20
            and isinstance(f[1], str) and 0 < len(f[1]) <= MAX_FAULT_CHARS
            and _is_int(f[2]) and 0 < f[2] < 1 << 40 for f in faults):
        raise ProtocolError("body", "env_errors must be a list of [env, why, count]")
    return [(f[0], f[1], f[2]) for f in faults]


@dataclass
class EvalRequest:
    """What an EVAL message asks of a worker."""

    id: int
    episodes: int
    seed: int
    greedy: bool


def parse_eval_request(body: Mapping[str, Any]) -> EvalRequest:
    ident, episodes, seed = body.get("id"), body.get("episodes"), body.get("seed")
    greedy = body.get("greedy")
    if not (_is_int(ident) and _is_int(episodes) and _is_int(seed)) or episodes < 1 \
            or episodes > MAX_EPISODES_PER_MESSAGE or not isinstance(greedy, bool):
        raise ProtocolError("body", "eval needs id, episodes (>= 1), seed and greedy")
    return EvalRequest(ident, episodes, seed, greedy)


def parse_evaluated(body: Mapping[str, Any]) -> tuple[int, list[Episode]]:
    """The evaluation id and the episodes an EVALUATED message reports: returns and lengths
    of one size, and optionally successes (true, false or null per episode)."""
    ident, returns, lengths = body.get("id"), body.get("returns"), body.get("lengths")
    successes = body.get("successes")
    if not _is_int(ident) or not isinstance(returns, list) or not isinstance(lengths, list) \
            or len(returns) != len(lengths) or len(returns) > MAX_EPISODES_PER_MESSAGE:
        raise ProtocolError("body", "evaluated needs id, and returns and lengths of one size")
    if not all(_finite_number(r) for r in returns) or not all(
            _is_int(n) and n >= 0 for n in lengths):
        raise ProtocolError("body", "evaluated returns must be finite, lengths counts")
    if successes is None:
        successes = [None] * len(returns)
    elif not isinstance(successes, list) or len(successes) != len(returns) or not all(
            x is None or isinstance(x, bool) for x in successes):
        raise ProtocolError("body", "evaluated successes must be one true, false or null "
                                    "per episode")
    return ident, [Episode(float(r), int(n), x)
                   for r, n, x in zip(returns, lengths, successes, strict=True)]


def evaluated_body(ident: int, episodes: Sequence[Episode]) -> dict[str, Any]:
    """The body of an EVALUATED message (``parse_evaluated``'s inverse)."""
    body: dict[str, Any] = {"id": ident, "returns": [e.ret for e in episodes],
                            "lengths": [e.length for e in episodes]}
    if any(e.success is not None for e in episodes):
        body["successes"] = [e.success for e in episodes]
    return body


def _finite_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
