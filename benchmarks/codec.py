"""Wire codec throughput: encode + decode of transition chunks and one episode buffer.

    python benchmarks/codec.py [--chunk 1000] [--dim 128] [--repeats 200] [--lanes 50]

`--lanes L`: the episode's steps have L polyline slots (the default config's 50) indexing 2L
distinct polylines of 20 waypoints, carried once per episode, as every actor sends them.

Last line: one JSON object with transitions per second (encode, decode) and episode bytes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

# run as `python benchmarks/codec.py`, this folder comes first on sys.path, and its distributed.py
# would shadow the `distributed` package
sys.path = [p for p in sys.path if Path(p).resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from common.experience import EpisodeBuffer, Transitions  # noqa: E402
from distributed.codec import decode, encode  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--chunk", type=int, default=1000)
    p.add_argument("--dim", type=int, default=128)
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--lanes", type=int, default=50)
    args = p.parse_args()
    rng = np.random.default_rng(0)
    n, d = args.chunk, args.dim
    t = Transitions(
        rng.normal(size=(n, d)).astype(np.float32),
        rng.integers(11, size=n),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, d)).astype(np.float32),
        np.zeros(n, bool),
        np.ones(n, np.int64),
    )
    blob = encode(t)
    t0 = time.perf_counter()
    for _ in range(args.repeats):
        encode(t)
    enc = args.repeats * n / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(args.repeats):
        decode(blob)
    dec = args.repeats * n / (time.perf_counter() - t0)
    steps, tracked = 150, 8
    ep = EpisodeBuffer(
        rng.normal(size=(steps, tracked, d)).astype(np.float32),
        np.tile(np.arange(tracked), (steps, 1)),
        np.zeros((steps, tracked, 20, 3), np.float32),
        np.ones((steps, tracked, 1, 16, 2), np.float32),  # one anchor of 16 points, as the default config's
        np.zeros((steps, tracked, 3), np.float32),
        np.zeros((steps, tracked, 80, 2), np.float32),
        np.ones((steps, tracked, 80), bool),
        rng.integers(-1, 2 * args.lanes, (steps, args.lanes)).astype(np.int32),
        rng.normal(size=(2 * args.lanes, 20, 3)).astype(np.float32),  # the episode's distinct polylines
        np.ones((2 * args.lanes, 20), bool),
        1,
        "merge:0",
    )
    ep_blob = encode(ep)
    t0 = time.perf_counter()
    for _ in range(20):
        decode(encode(ep))
    ep_ms = (time.perf_counter() - t0) / 20 * 1e3
    print(f"transitions (chunk {n}, D = {d}): encode {enc:,.0f}/s, decode {dec:,.0f}/s, {len(blob) / n:.0f} bytes each")
    print(
        f"episode buffer ({steps} steps x {tracked} agents, {args.lanes} lanes): "
        f"{len(ep_blob) / 1e6:.2f} MB, encode+decode {ep_ms:.1f} ms"
    )
    print(
        json.dumps(
            {
                "encode_per_s": enc,
                "decode_per_s": dec,
                "bytes_per_transition": len(blob) / n,
                "episode_bytes": len(ep_blob),
                "episode_roundtrip_ms": ep_ms,
            }
        )
    )


if __name__ == "__main__":
    main()
