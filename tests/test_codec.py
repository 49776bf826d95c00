"""The msgpack wire codec: round trips, rejections, and a fuzz test that nothing else escapes."""

from __future__ import annotations

import contextlib
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.experience import EpisodeBuffer, Transitions
from distributed.codec import SCHEMA_VERSION, CodecError, Limits, Source, Weights, decode, decode_envelope, encode


def transitions(n: int = 4, d: int = 3) -> Transitions:
    rng = np.random.default_rng(n)
    return Transitions(
        rng.normal(size=(n, d)).astype(np.float32),
        np.arange(n),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, d)).astype(np.float32),
        np.array([False] * (n - 1) + [True]),
        np.full(n, 7),
    )


def episode(t: int = 5) -> EpisodeBuffer:
    rng = np.random.default_rng(0)
    return EpisodeBuffer(
        rng.normal(size=(t, 2, 3)).astype(np.float32),
        np.array([[4, -1]] * t),
        np.zeros((t, 2, 4, 3), np.float32),
        np.ones((t, 2, 1, 16, 2), np.float32),
        rng.normal(size=(t, 2, 3)).astype(np.float32),
        rng.normal(size=(t, 2, 6, 2)).astype(np.float32),
        np.ones((t, 2, 6), bool),
        np.tile(np.array([0, 2, 1, -1], np.int32), (t, 1)),
        rng.normal(size=(3, 5, 3)).astype(np.float32),
        np.ones((3, 5), bool),
        3,
        "merge:5",
    )


def test_round_trips() -> None:
    t = transitions()
    back = decode(encode(t))
    assert isinstance(back, Transitions)
    for name in ("z", "action", "reward", "z_next", "done", "version"):
        np.testing.assert_array_equal(getattr(back, name), getattr(t, name))
        assert getattr(back, name).flags.writeable
    e = episode()
    eb = decode(encode(e))
    assert isinstance(eb, EpisodeBuffer) and eb.version == 3 and eb.scenario == "merge:5"
    for name in ("futures", "lane_index", "lanes", "lanes_valid"):
        np.testing.assert_array_equal(getattr(eb, name), getattr(e, name))
    assert decode(encode({"reward": 1.5})) == {"reward": 1.5}


def test_source_and_weights_round_trip() -> None:
    env = decode_envelope(encode(transitions(), Source(actor=3, incarnation=2, episode=9)))
    assert env.kind == "transitions" and env.source == Source(3, 2, 9)
    w = Weights({"a.weight": np.ones((2, 3), np.float32), "n": np.array(4)}, version=5, published_at=12.5)
    back = decode(encode(w))
    assert isinstance(back, Weights) and (back.version, back.published_at) == (5, 12.5)
    np.testing.assert_array_equal(back.arrays["a.weight"], w.arrays["a.weight"])


def test_columnar_is_compact() -> None:
    # one array per field: the payload is about the raw bytes, not a map per transition
    t = transitions(n=1000, d=8)
    raw = sum(getattr(t, f).nbytes for f in ("z", "action", "reward", "z_next", "done", "version"))
    assert len(encode(t)) < raw + 1000


def _tamper(blob: bytes, fn) -> bytes:  # type: ignore[no-untyped-def]
    msg = msgpack.unpackb(blob, raw=False)
    fn(msg)
    return msgpack.packb(msg, use_bin_type=True)


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda m: m.update(v=SCHEMA_VERSION + 1), "schema version"),
        (lambda m: m.update(kind="gradients"), "unknown message kind"),
        (lambda m: m.update(kind="weights"), "weights: missing or bad meta"),
        (lambda m: m.pop("src"), "schema version|not a message"),
        (lambda m: m["src"].update(actor=-1), "bad source"),
        (lambda m: m["src"].pop("incarnation"), "bad source"),
        (lambda m: m["body"].pop("reward"), "fields"),
        (lambda m: m["body"]["action"].update(dtype="<f8"), "is float64, expected int64"),
        (lambda m: m["body"]["z_next"].update(shape=[4, 2], data=m["body"]["z_next"]["data"][:32]), "dimension D"),
        (lambda m: m["body"]["reward"].update(shape=[3], data=m["body"]["reward"]["data"][:12]), "different lengths"),
        (lambda m: m["body"]["z"].update(data=b"\x00" * 5), "bytes for shape"),
        (lambda m: m["body"]["z"].update(dtype="|O"), "not allowed on the wire"),
        (lambda m: m["body"]["z"].update(dtype=","), "not allowed on the wire"),
        (lambda m: m["body"]["z"].update(shape=[10**9, 10**3]), "over the array limit"),
        (lambda m: m["body"]["z"].update(shape=[2**32, 2**32], data=b""), "over the array limit"),  # wraps int64
        (lambda m: m["body"].update({b"z": m["body"].pop("z")}), "field names must be strings"),
    ],
)
def test_bad_messages_are_rejected_with_a_reason(mutate, needle: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(CodecError, match=needle):
        decode(_tamper(encode(transitions()), mutate))


def _shrink(m: dict[str, Any], field: str, shape: list[int], dtype: str) -> None:
    a = np.zeros(shape, np.dtype(dtype))
    m["body"][field] = {"dtype": a.dtype.str, "shape": shape, "data": a.tobytes()}


def _index(m: dict[str, Any], value: int) -> None:
    a = np.full((5, 4), value, np.int32)
    m["body"]["lane_index"] = {"dtype": a.dtype.str, "shape": [5, 4], "data": a.tobytes()}


def _no_lanes(m: dict[str, Any]) -> None:
    _shrink(m, "lanes", [0, 5, 3], "float32")
    _shrink(m, "lanes_valid", [0, 5], "bool")


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda m: m["body"].pop("lanes_valid"), "episode lanes: fields"),
        (lambda m: _shrink(m, "lanes_valid", [2, 5], "bool"), "episode lanes: fields have different lengths"),
        (lambda m: _shrink(m, "lanes_valid", [3, 4], "bool"), "dimension W is 4, elsewhere 5"),
        (lambda m: _shrink(m, "lane_index", [4, 4], "int32"), "different lengths"),
        (lambda m: _shrink(m, "lane_index", [5, 4], "int64"), "lane_index' is int64, expected int32"),
        (lambda m: _no_lanes(m), "lane_index outside [-1, 0)"),
        (lambda m: _index(m, -2), "lane_index outside [-1, 3)"),
        (lambda m: _index(m, 3), "lane_index outside [-1, 3)"),
    ],
)
def test_bad_episode_lanes_are_rejected_with_a_reason(mutate, needle: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(CodecError, match=None) as err:
        decode(_tamper(encode(episode()), mutate))
    assert needle in str(err.value)


def test_size_limits() -> None:
    blob = encode(transitions(n=100))
    with pytest.raises(CodecError, match="over the limit"):
        decode(blob, Limits(max_message_bytes=100))
    with pytest.raises(CodecError, match="rows is over the limit"):
        decode(blob, Limits(max_rows=10))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000))
def test_random_bytes_never_escape_as_anything_but_codec_errors(blob: bytes) -> None:
    with contextlib.suppress(CodecError):
        decode(blob)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 255))
def test_mutated_messages_decode_whole_or_not_at_all(position: int, value: int) -> None:
    good = encode(transitions())
    blob = bytearray(good)
    blob[position % len(blob)] = value
    try:
        out = decode(bytes(blob))
    except CodecError:
        return
    if isinstance(out, Transitions):  # accepted: then it is a complete, consistent chunk
        n = len(out.action)
        assert all(len(getattr(out, f)) == n for f in ("z", "reward", "z_next", "done", "version"))
        assert out.z.shape == out.z_next.shape
