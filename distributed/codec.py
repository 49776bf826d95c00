"""The wire format between actors and the learner: msgpack, columnar, versioned, validated.

A message is a msgpack map {"v": SCHEMA_VERSION, "kind": KIND, "src": {actor, incarnation, episode},
"body": {...}}; numpy arrays travel as {"dtype", "shape", "data"} (one array per field per chunk,
never one map per transition). `src` says which incarnation of which rollout actor sent it, during
which of its episodes: the learner stages an episode's transitions under it and drops the staged
part of an actor that died. Weights travel the same way (kind "weights", tensors as arrays), so
nothing on the wire is ever pickled.
Decoding checks sizes before allocating (message bytes, array bytes, nesting), then the schema of
the kind (field names, dtypes, shapes that agree), and only then builds the object, so a bad
message is rejected whole with a `CodecError` and nothing half-built escapes. Never pickle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import msgpack
import numpy as np

from common.experience import EpisodeBuffer, Transitions

SCHEMA_VERSION = 6
"""6: an episode buffer's lanes once per episode, its distinct polylines and each step's index
into them (5: one lane table per step; 4: each agent's anchors' points instead of its speed)."""
# the only dtypes on the wire (little-endian); anything else is rejected before numpy parses it
WIRE_DTYPES = {"<f4": np.float32, "<f8": np.float64, "<i8": np.int64, "<i4": np.int32, "|b1": np.bool_, "|u1": np.uint8}


class CodecError(ValueError):
    """A message was malformed, of another schema version, or over a size limit."""


@dataclass(frozen=True)
class Source:
    """Who sent a message: rollout actor index, its incarnation (restart count), its episode number."""

    actor: int = 0
    incarnation: int = 0
    episode: int = 0


@dataclass
class Weights:
    """A published weight version: the networks' state_dict as arrays, its sequence number, publish time."""

    arrays: dict[str, np.ndarray]
    version: int
    published_at: float


Payload = Transitions | EpisodeBuffer | Weights | dict[str, float]


@dataclass(frozen=True)
class Envelope:
    kind: str
    source: Source
    payload: Payload


@dataclass(frozen=True)
class Limits:
    max_message_bytes: int = 64 * 2**20
    max_array_bytes: int = 32 * 2**20
    max_rows: int = 1_000_000
    max_fields: int = 1024
    """Entries of any one map (a weights message holds one per tensor)."""


# field -> (dtype, trailing shape; None = any length, "D" etc. = must agree across fields)
TRANSITION_SCHEMA: dict[str, tuple[str, tuple[Any, ...]]] = {
    "z": ("float32", ("D",)),
    "action": ("int64", ()),
    "reward": ("float32", ()),
    "z_next": ("float32", ("D",)),
    "done": ("bool", ()),
    "version": ("int64", ()),
}
EPISODE_SCHEMA: dict[str, tuple[str, tuple[Any, ...]]] = {
    "z": ("float32", ("N", "D")),
    "ids": ("int64", ("N",)),
    "ego_plan": ("float32", ("N", "To", 3)),
    "anchor": ("float32", ("N", "R", "K", 2)),
    "pose": ("float32", ("N", 3)),
    "futures": ("float32", ("N", "Tf", 2)),
    "future_valid": ("bool", ("N", "Tf")),
    "lane_index": ("int32", ("L",)),
}
EPISODE_LANES_SCHEMA: dict[str, tuple[str, tuple[Any, ...]]] = {
    "lanes": ("float32", ("W", 3)),
    "lanes_valid": ("bool", ("W",)),
}
"""An episode's distinct polylines: one row each, not one per step."""


def _pack_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def _unpack_array(obj: Any, name: str, limits: Limits) -> np.ndarray:
    if not isinstance(obj, dict) or set(obj) != {"dtype", "shape", "data"}:
        raise CodecError(f"field '{name}' is not an array")
    if not isinstance(obj["dtype"], str) or obj["dtype"] not in WIRE_DTYPES:  # a list is unhashable
        raise CodecError(f"field '{name}': dtype {obj['dtype']!r} is not allowed on the wire")
    dtype = np.dtype(WIRE_DTYPES[obj["dtype"]])
    shape = obj["shape"]
    if not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape) or len(shape) > 8:
        raise CodecError(f"field '{name}': bad shape {shape!r}")
    n = math.prod(shape)  # Python ints: a product numpy's int64 would wrap cannot slip under the limit
    if n * dtype.itemsize > limits.max_array_bytes:
        raise CodecError(f"field '{name}': {n * dtype.itemsize} bytes is over the array limit")
    data = obj["data"]
    if not isinstance(data, bytes) or len(data) != n * dtype.itemsize:
        raise CodecError(f"field '{name}': {len(data) if isinstance(data, bytes) else '?'} bytes for shape {shape}")
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def _check(
    arrays: dict[str, np.ndarray], schema: dict[str, tuple[str, tuple[Any, ...]]], kind: str, limits: Limits
) -> int:
    if set(arrays) != set(schema):
        raise CodecError(f"{kind}: fields {sorted(arrays)} differ from {sorted(schema)}")
    rows: set[int] = set()
    dims: dict[str, int] = {}
    for name, (dtype, trailing) in schema.items():
        a = arrays[name]
        if a.dtype != np.dtype(dtype):
            raise CodecError(f"{kind}: field '{name}' is {a.dtype}, expected {dtype}")
        if a.ndim != 1 + len(trailing):
            raise CodecError(f"{kind}: field '{name}' has {a.ndim} dimensions, expected {1 + len(trailing)}")
        rows.add(a.shape[0])
        for size, want in zip(a.shape[1:], trailing, strict=True):
            if isinstance(want, int):
                if size != want:
                    raise CodecError(f"{kind}: field '{name}' has size {size} where {want} is required")
            elif dims.setdefault(want, size) != size:
                raise CodecError(f"{kind}: field '{name}': dimension {want} is {size}, elsewhere {dims[want]}")
    if len(rows) != 1:
        raise CodecError(f"{kind}: fields have different lengths {sorted(rows)}")
    (n,) = rows
    if n > limits.max_rows:
        raise CodecError(f"{kind}: {n} rows is over the limit")
    return n


def encode(message: Payload, source: Source = Source()) -> bytes:
    body: dict[str, Any]
    if isinstance(message, Transitions):
        body = {f.name: _pack_array(getattr(message, f.name)) for f in fields(Transitions)}
        kind = "transitions"
    elif isinstance(message, EpisodeBuffer):
        body = {name: _pack_array(getattr(message, name)) for name in (*EPISODE_SCHEMA, *EPISODE_LANES_SCHEMA)}
        body["meta"] = {"version": int(message.version), "scenario": str(message.scenario)}
        kind = "episode"
    elif isinstance(message, Weights):
        body = {
            "arrays": {k: _pack_array(v) for k, v in message.arrays.items()},
            "meta": {"version": int(message.version), "published_at": float(message.published_at)},
        }
        kind = "weights"
    elif isinstance(message, dict):
        body = {str(k): float(v) for k, v in message.items()}
        kind = "stats"
    else:
        raise TypeError(f"cannot encode {type(message).__name__}")
    src = {"actor": int(source.actor), "incarnation": int(source.incarnation), "episode": int(source.episode)}
    return msgpack.packb({"v": SCHEMA_VERSION, "kind": kind, "src": src, "body": body}, use_bin_type=True)


def decode(blob: bytes, limits: Limits = Limits()) -> Payload:
    """The message's payload, or CodecError; nothing is returned unless every check passed."""
    return decode_envelope(blob, limits).payload


def decode_envelope(blob: bytes, limits: Limits = Limits()) -> Envelope:
    """Kind, source and payload, or CodecError; nothing is returned unless every check passed."""
    if not isinstance(blob, bytes):
        raise CodecError(f"a message is bytes, not {type(blob).__name__}")
    if len(blob) > limits.max_message_bytes:
        raise CodecError(f"message of {len(blob)} bytes is over the limit of {limits.max_message_bytes}")
    try:
        msg = msgpack.unpackb(
            blob,
            raw=False,
            max_bin_len=limits.max_array_bytes,
            max_str_len=1 << 16,
            max_array_len=64,
            max_map_len=limits.max_fields,
            max_ext_len=0,
            strict_map_key=True,
        )
    except (msgpack.UnpackException, ValueError, TypeError) as exc:
        raise CodecError(f"not a valid message: {exc}") from exc
    # the version first: a message of another version may have other top-level keys
    if isinstance(msg, dict) and "v" in msg and msg["v"] != SCHEMA_VERSION:
        raise CodecError(f"schema version {msg['v']!r}, this code reads version {SCHEMA_VERSION}")
    if not isinstance(msg, dict) or set(msg) != {"v", "kind", "src", "body"} or not isinstance(msg["body"], dict):
        raise CodecError("not a message of this project")
    kind, body, src = msg["kind"], msg["body"], msg["src"]
    if (
        not isinstance(src, dict)
        or set(src) != {"actor", "incarnation", "episode"}
        or not all(isinstance(v, int) and 0 <= v < 2**62 for v in src.values())
    ):
        raise CodecError("bad source (actor, incarnation, episode)")
    return Envelope(str(kind), Source(**src), _payload(kind, body, limits))


def _payload(kind: Any, body: dict[Any, Any], limits: Limits) -> Payload:
    if not all(isinstance(k, str) for k in body):  # msgpack's strict keys still admit bytes
        raise CodecError(f"{kind}: field names must be strings")
    if kind == "stats":
        if not all(isinstance(v, float) for v in body.values()):
            raise CodecError("stats: values must be numbers")
        return dict(body)
    if kind == "transitions":
        arrays = {k: _unpack_array(v, k, limits) for k, v in body.items()}
        _check(arrays, TRANSITION_SCHEMA, kind, limits)
        return Transitions(**{k: a.copy() for k, a in arrays.items()})
    if kind == "episode":
        meta = body.pop("meta", None)
        if (
            not isinstance(meta, dict)
            or not isinstance(meta.get("version"), int)
            or not isinstance(meta.get("scenario"), str)
        ):
            raise CodecError("episode: missing or bad meta")
        arrays = {k: _unpack_array(v, k, limits) for k, v in body.items()}
        lanes = {k: arrays.pop(k) for k in EPISODE_LANES_SCHEMA if k in arrays}
        _check(arrays, EPISODE_SCHEMA, kind, limits)
        _check(lanes, EPISODE_LANES_SCHEMA, "episode lanes", limits)
        index = arrays["lane_index"]
        if index.size and (index.min() < -1 or index.max() >= len(lanes["lanes"])):
            raise CodecError(f"episode: lane_index outside [-1, {len(lanes['lanes'])}) (the episode's polylines)")
        return EpisodeBuffer(
            **{k: a.copy() for k, a in {**arrays, **lanes}.items()}, version=meta["version"], scenario=meta["scenario"]
        )
    if kind == "weights":
        meta, packed = body.get("meta"), body.get("arrays")
        if (
            set(body) != {"meta", "arrays"}
            or not isinstance(meta, dict)
            or not isinstance(meta.get("version"), int)
            or not isinstance(meta.get("published_at"), float)
            or not isinstance(packed, dict)
        ):
            raise CodecError("weights: missing or bad meta")
        arrays = {str(k): _unpack_array(v, str(k), limits).copy() for k, v in packed.items()}
        return Weights(arrays, meta["version"], meta["published_at"])
    raise CodecError(f"unknown message kind {kind!r}")
