"""The wire: every kind round-trips; every malformed message is rejected with its reason."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from a3c.wire import protocol as P
from a3c.wire.protocol import (
    EVALUATED,
    STATS,
    Episode,
    Message,
    ProtocolError,
    Stats,
    decode,
    encode,
    evaluated_body,
    parse_evaluated,
    parse_stats,
    require,
    success_rate,
)


def header_of(msg: Message) -> dict:
    return msgpack.unpackb(encode(msg)[0])


def frames_with(header: dict, *buffers: bytes) -> list[bytes]:
    return [msgpack.packb(header, use_bin_type=True), *buffers]


def reason(frames, **kw) -> str:
    with pytest.raises(ProtocolError) as e:
        decode(frames, **kw)
    return e.value.reason


@pytest.mark.parametrize("kind", sorted(P.KINDS))
def test_every_kind_round_trips(kind):
    rng = np.random.default_rng(0)
    tensors = {
        "f32": rng.normal(size=(3, 4)).astype(np.float32),
        "f16": rng.normal(size=5).astype(np.float16),
        "u8": rng.integers(0, 255, size=(2, 2, 3), dtype=np.uint8),
        "i64": rng.integers(-9, 9, size=4),
        "b": np.array([True, False]),
        "empty": np.zeros((0, 3), np.float32),
    }
    msg = Message(kind, run_id="r1", worker_id="w1", seq=7, version=42,
                  body={"x": [1, 2.5, "s"], "nested": {"a": None}}, tensors=tensors)
    got = decode([bytes(memoryview(f)) for f in encode(msg)])
    assert (got.kind, got.run_id, got.worker_id, got.seq, got.version) == (kind, "r1", "w1", 7, 42)
    assert got.body == msg.body
    assert list(got.tensors) == list(tensors)
    for name, arr in tensors.items():
        assert got.tensors[name].dtype == arr.dtype
        np.testing.assert_array_equal(got.tensors[name], arr)


def test_decode_is_zero_copy():
    arr = np.arange(1000, dtype=np.float32)
    frames = [bytes(memoryview(f)) for f in encode(Message(P.PARAMS, tensors={"p": arr}))]
    got = decode(frames).tensors["p"]
    assert not got.flags.owndata and not got.flags.writeable  # a view of the received frame


def test_a_flat_vector_is_checked_by_its_sum_of_squares_which_gives_its_norm():
    """A gradient or parameter vector is scanned once: its norm (the learner clips with it)
    is finite only if every value is; values whose squares overflow float32 are refused."""
    g = np.random.default_rng(0).normal(size=100_000).astype(np.float32)
    got = decode(encode(Message(P.GRADIENTS, tensors={"grad": g})))
    assert got.norms["grad"] == pytest.approx(float(np.linalg.norm(g.astype(np.float64))),
                                              rel=1e-5)
    assert decode(encode(Message(P.ROLLOUT, tensors={"obs": g}))).norms == {}  # only those
    huge = np.full(8, 1e20, np.float32)  # finite, but not a gradient anyone should apply
    assert reason(encode(Message(P.GRADIENTS, tensors={"grad": huge}))) == "nonfinite"
    assert decode(encode(Message(P.ROLLOUT, tensors={"obs": huge}))).tensors["obs"][0] == 1e20


def valid_header(**changes) -> dict:
    h = header_of(Message(P.GRADIENTS, run_id="r", worker_id="w", seq=1, version=0,
                          tensors={"grad": np.zeros(4, np.float32)}))
    h.update(changes)
    return h


GRAD = np.zeros(4, np.float32).tobytes()


@pytest.mark.parametrize("frames,want", [
    ([], "frames"),
    ([b"\xc1\xff garbage"], "msgpack"),
    ([msgpack.packb([1, 2, 3])], "header"),
    ([msgpack.packb({"k": "hello"})], "header"),
    (frames_with(valid_header(p=99), GRAD), "version"),
    (frames_with(valid_header(k="teleport"), GRAD), "kind"),
    (frames_with(valid_header(r=5), GRAD), "header"),
    (frames_with(valid_header(s=-1), GRAD), "header"),
    (frames_with(valid_header(s=True), GRAD), "header"),
    (frames_with(valid_header(b=[1]), GRAD), "header"),
    (frames_with(valid_header()), "frames"),  # tensor announced, frame missing
    (frames_with(valid_header(), GRAD, GRAD), "frames"),  # one frame too many
    (frames_with(valid_header(t=[["grad", "object", [4]]]), GRAD), "dtype"),
    (frames_with(valid_header(t=[["grad", "complex64", [2]]]), GRAD), "dtype"),
    (frames_with(valid_header(t=[["grad", "float32", [5]]]), GRAD), "size"),
    (frames_with(valid_header(t=[["grad", "float32", [-4]]]), GRAD), "shape"),
    (frames_with(valid_header(t=[["grad", "float32", [1] * 9]]), GRAD), "shape"),
    (frames_with(valid_header(t=[["grad", "float32"]]), GRAD), "header"),
    (frames_with(valid_header(t=[["g", "float32", [4]], ["g", "float32", [4]]]), GRAD, GRAD),
     "header"),
    (frames_with(valid_header(), np.array([0, np.nan, 0, 0], np.float32).tobytes()),
     "nonfinite"),
    (frames_with(valid_header(), np.array([0, np.inf, 0, 0], np.float32).tobytes()),
     "nonfinite"),
])
def test_rejections_name_their_reason(frames, want):
    assert reason(frames) == want


def test_size_limit_is_enforced_before_parsing():
    big = np.zeros(1000, np.float32)
    frames = encode(Message(P.GRADIENTS, tensors={"grad": big}))
    assert reason(frames, max_bytes=2000) == "too_large"
    assert decode(frames, max_bytes=10_000).tensors["grad"].shape == (1000,)


def test_require_checks_names_shapes_and_dtypes():
    msg = decode(encode(Message(P.GRADIENTS, tensors={"grad": np.zeros(4, np.float32)})))
    require(msg, {"grad": (4,)}, {"grad": "float32"})
    for shapes, dtypes, want in [({"grad": (5,)}, None, "shape"),
                                 ({"other": (4,)}, None, "shape"),
                                 ({"grad": (4,), "x": (1,)}, None, "shape"),
                                 ({"grad": (4,)}, {"grad": "float16"}, "dtype")]:
        with pytest.raises(ProtocolError) as e:
            require(msg, shapes, dtypes)
        assert e.value.reason == want


def test_stats_round_trip_and_rejections():
    s = Stats(steps=10, episodes=[Episode(1.5, 3), Episode(-2.0, 7, True),
                                  Episode(0.0, 2, False)],
              sps=5.0, wait_s=0.1, losses={"value_loss": 0.25})
    body = s.to_body()
    assert body["episodes"] == [[1.5, 3], [-2.0, 7, True], [0.0, 2, False]]
    assert parse_stats(decode(encode(Message(STATS, body=body))).body) == s
    for body in [{"steps": -1}, {"steps": 1.5}, {"sps": float("nan")}, {"episodes": "x"},
                 {"episodes": [[1.0]]}, {"episodes": [[float("inf"), 3]]},
                 {"episodes": [[1.0, -3]]}, {"episodes": [[1.0, 3, 1]]},
                 {"episodes": [[1.0, 3, True, 4]]}, {"losses": {"a": "b"}}, {"losses": [1]},
                 {"wait_s": -1.0}]:
        with pytest.raises(ProtocolError) as e:
            parse_stats(body)
        assert e.value.reason == "body"


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=64), min_size=0, max_size=4))
def test_random_frames_only_ever_raise_protocol_error(frames):
    try:
        decode(frames)
    except ProtocolError as e:
        assert e.reason in P.REASONS


header_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**40, 2**40) | st.floats() | st.text(max_size=8)
    | st.binary(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=3),
                                                                      children, max_size=4),
    max_leaves=12)


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(["p", "k", "r", "w", "s", "v", "b", "t"]), header_values,
       st.integers(0, 2))
def test_mutated_headers_decode_or_are_rejected(key, value, extra_frames):
    header = valid_header(**{key: value})
    frames = frames_with(header, *([GRAD] * extra_frames))
    try:
        msg = decode(frames)
    except ProtocolError as e:
        assert e.reason in P.REASONS
        return
    # anything accepted is well formed
    assert msg.kind in P.KINDS and isinstance(msg.body, dict)
    assert len(msg.tensors) == extra_frames


@settings(max_examples=300, deadline=None)
@given(header_values, header_values, header_values, st.binary(max_size=40))
def test_mutated_tensor_specs_decode_or_are_rejected(name, dtype, shape, payload):
    frames = frames_with(valid_header(t=[[name, dtype, shape]]), payload)
    try:
        msg = decode(frames)
    except ProtocolError as e:
        assert e.reason in P.REASONS
        return
    (arr,) = msg.tensors.values()
    assert arr.nbytes == len(payload)


@pytest.mark.parametrize("wire,eps,ratio", [("float16", 2 ** -11, 0.5), ("bfloat16", 2 ** -8, 0.5),
                                            ("float32", 0.0, 1.0)])
def test_wire_dtype_round_trip_within_its_precision_and_bytes_shrink(wire, eps, ratio):
    from a3c.wire.protocol import encode as enc

    rng = np.random.default_rng(0)
    grad = (rng.standard_normal(10_000) * 10.0 ** rng.uniform(-4, 3, 10_000)).astype(np.float32)
    msg = Message("gradients", run_id="r", worker_id="w", seq=1, version=2,
                  tensors={"grad": grad, "obs": np.arange(6, dtype=np.float32)})
    frames = enc(msg, wire)
    out = decode(frames)
    got = out.tensors["grad"]
    assert got.dtype == np.float32 and got.shape == grad.shape
    np.testing.assert_allclose(got, grad, rtol=eps, atol=1e-7 if wire == "float16" else 0)
    assert len(frames[1]) == grad.nbytes * ratio  # gradients shrink...
    assert out.tensors["obs"].dtype == np.float32  # ...other tensors travel as they are
    np.testing.assert_array_equal(out.tensors["obs"], np.arange(6))


def test_float16_wire_saturates_instead_of_overflowing_to_inf():
    from a3c.wire.protocol import encode as enc

    grad = np.array([1e6, -1e6, 1.0], dtype=np.float32)
    got = decode(enc(Message("gradients", tensors={"grad": grad}), "float16")).tensors["grad"]
    assert np.isfinite(got).all() and got[0] == np.finfo(np.float16).max and got[2] == 1.0


def test_evaluated_bodies_round_trip_with_and_without_successes():
    plain = [Episode(1.0, 4), Episode(-2.5, 9)]
    flagged = [Episode(1.0, 4, True), Episode(0.0, 9, False), Episode(3.0, 1)]
    for episodes in (plain, flagged):
        body = decode(encode(Message(EVALUATED, body=evaluated_body(7, episodes)))).body
        assert parse_evaluated(body) == (7, episodes)
    assert "successes" not in evaluated_body(7, plain)  # what older learners read
    assert success_rate(flagged) == 0.5 and success_rate(plain) is None
    good = {"id": 1, "returns": [1.0, 2.0], "lengths": [3, 4]}
    for successes in ([True], [1, 0], "yes", [True, "no"]):
        with pytest.raises(ProtocolError) as e:
            parse_evaluated({**good, "successes": successes})
        assert e.value.reason == "body"
