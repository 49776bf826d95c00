"""Distributed throughput on this machine: actors' env steps/s, learner ingest, weight latency, staleness.

    python benchmarks/distributed.py [--config configs/default.yaml] [--seconds 60] [--cpus 2]
                                     [--set KEY=VALUE] [--training-only | --learner-only]

1. Online learning on a private Ray (`--cpus` CPUs) with 1, then 2 rollout actors, each for
   `--seconds` after a warm-up: total env steps/s as the learner counts them, training included
   (the learner runs its Q and belief updates on the same cores). From the 2-actor run: median
   staleness (learner version minus the version that acted, per transition), the median time
   from a weight publish to an actor holding it, and the median duration of a pull itself. Then
   the same 1 and 2 actors with a variant that trains nothing: how the actors alone scale.
2. Learner ingest: transition chunks of `distributed.chunk_size` decoded, validated, staged and
   committed to replay by the learner service (no training), in this process; and the same
   through Ray calls to a learner actor.

`--training-only`: part 1 with training only (the 1- and 2-actor figures), for comparing settings.
`--learner-only`: no Ray, no actors: the learner's ingest in process and its training capacity (a
Q update, a belief update per 100-step episode), for comparing the learner's code.
Last line: one JSON object with steps_per_s_1, steps_per_s_2, ingest_per_s, publish_ms,
staleness_median (and the other figures).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

# run as `python benchmarks/distributed.py`, this file's folder comes first on sys.path and its
# name would shadow the `distributed` package
sys.path = [p for p in sys.path if Path(p).resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402
import ray  # noqa: E402

from common.config import Config  # noqa: E402
from common.experience import EpisodeBuffer, Transitions  # noqa: E402
from common.variants import get_variant  # noqa: E402
from distributed.builder import build_learner  # noqa: E402
from distributed.cluster import connect  # noqa: E402
from distributed.codec import Source, encode  # noqa: E402
from distributed.launch import new_run_config  # noqa: E402
from distributed.learner_service import LearnerService  # noqa: E402
from distributed.ray_runner import RayRunner  # noqa: E402
from learner.models.anchor import anchor_shape  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def throughput(
    cfg: Config, init: Path | None, actors: int, seconds: float, warmup: float, variant: str
) -> dict[str, Any]:
    marks: dict[str, tuple[float, int]] = {}

    def watch(runner: RayRunner, s: dict[str, Any]) -> None:
        now = time.monotonic()
        if "start" not in marks and now - marks["created"][0] > warmup:
            marks["start"] = (now, s["env_steps"])
        elif "start" in marks and "end" not in marks and now - marks["start"][0] >= seconds:
            marks["end"] = (now, s["env_steps"])
            marks["staleness"] = (0.0, -1 if s["staleness_median"] is None else int(s["staleness_median"]))
            runner.request_stop()

    with TemporaryDirectory() as out:
        runner = RayRunner(cfg, get_variant(variant), Path(out), actors, init, None, False)
        marks["created"] = (time.monotonic(), 0)
        runner.run(on_status=watch)
    (t0, s0), (t1, s1) = marks["start"], marks["end"]
    publish = np.concatenate([r["publish_ms"][1:] for r in runner.reports.values()])  # [0]: the initial pull
    pull = np.concatenate([r["pull_ms"][1:] for r in runner.reports.values()])
    return {
        "steps_per_s": (s1 - s0) / (t1 - t0),
        "per_actor": {i: r["env_steps"] for i, r in runner.reports.items()},
        "staleness_median": marks["staleness"][1],
        "publish_ms": float(np.median(publish)) if publish.size else None,
        "pull_ms": float(np.median(pull)) if pull.size else None,
        "waited": sum(r["waited"] for r in runner.reports.values()),
        "dropped": runner.status["dropped"],
    }


def fake_episode(cfg: Config, steps: int, version: int) -> tuple[list[Transitions], EpisodeBuffer]:
    """Random data of the config's sizes (ingest cost does not depend on the values)."""
    rng = np.random.default_rng(0)
    d, n, c = cfg.model.hidden_dim, cfg.observation.num_tracked, cfg.distributed.chunk_size
    chunks = [
        Transitions(
            rng.normal(size=(c, d)).astype(np.float32),
            rng.integers(0, 11, c),
            rng.normal(size=c).astype(np.float32),
            rng.normal(size=(c, d)).astype(np.float32),
            np.zeros(c, bool),
            np.full(c, version),
        )
        for _ in range(max(1, steps // c))
    ]
    t = len(chunks) * c
    o = cfg.observation
    # the road's distinct polylines: 55-81 in the test suite's 81-196-step episodes; a 1024-step drive sees more
    distinct = 4 * o.num_polylines
    ep = EpisodeBuffer(
        rng.normal(size=(t, n, d)).astype(np.float32),
        np.tile(np.arange(n), (t, 1)),
        np.zeros((t, n, cfg.model.ego_plan_steps, 3), np.float32),
        np.ones((t, n, *anchor_shape(cfg), 2), np.float32),
        np.zeros((t, n, 3), np.float32),
        rng.normal(size=(t, n, o.future_steps, 2)).astype(np.float32),
        np.ones((t, n, o.future_steps), bool),
        rng.integers(0, distinct, (t, o.num_polylines)).astype(np.int32),
        rng.normal(size=(distinct, o.waypoints, 3)).astype(np.float32),
        np.ones((distinct, o.waypoints), bool),
        version,
        "bench:0",
    )
    return chunks, ep


def ingest_in_process(cfg: Config, episodes: int) -> float:
    """Transitions/s through decode + validate + stage + commit to replay (a variant that trains
    nothing, and no weight publishing: `publish_ms` measures that)."""
    cfg = dataclasses.replace(cfg, distributed=dataclasses.replace(cfg.distributed, publish_every_episodes=10**9))
    svc = LearnerService(cfg, build_learner(cfg, get_variant("mcts-offline"), None))
    svc.register(0)
    chunks, ep = fake_episode(cfg, 1024, svc.version)
    blobs = [[encode(c, Source(0, 0, e)) for c in chunks] + [encode(ep, Source(0, 0, e))] for e in range(episodes)]
    t0 = time.perf_counter()
    for msgs in blobs:
        for b in msgs:
            assert svc.ingest(b)
    dt = time.perf_counter() - t0
    sent = episodes * sum(len(c) for c in chunks)
    assert svc.accepted["transitions"] == sent and len(svc.learner.replay) == min(sent, cfg.training.replay_capacity)
    return sent / dt


def publish_cost_ms(cfg: Config) -> float:
    """One weight version: state_dict copy and msgpack encoding (what `ray.put` then stores)."""
    svc = LearnerService(cfg, build_learner(cfg, get_variant("mcts-dqn-online-ego"), None))
    t0 = time.perf_counter()
    for _ in range(10):
        svc.publish()
    return (time.perf_counter() - t0) / 10 * 1e3


def learner_capacity(cfg: Config, steps_per_episode: int = 100) -> dict[str, float]:
    """Env steps/s one learner core can train on: Q updates at the update-to-data ratio plus one
    belief update per episode of `steps_per_episode` steps (one thread, as in the learner actor)."""
    import torch

    torch.set_num_threads(1)
    learner = build_learner(cfg, get_variant("mcts-dqn-online-ego"), None)
    chunks, ep = fake_episode(cfg, max(4 * cfg.training.batch_size, steps_per_episode), 1)
    learner.add_transitions(Transitions.concat(chunks))
    batch = cfg.training.batch_size
    t0 = time.perf_counter()
    for _ in range(100):
        learner.q_update(learner.replay.sample(batch, learner.rng))
    q_ms = (time.perf_counter() - t0) / 100 * 1e3
    ep = ep.first_steps(steps_per_episode)
    t0 = time.perf_counter()
    for _ in range(5):
        learner.add_episode(ep)
    belief_ms = (time.perf_counter() - t0) / 5 * 1e3
    per_step_ms = q_ms * cfg.training.update_to_data + belief_ms / steps_per_episode
    return {"q_update_ms": q_ms, "belief_update_ms": belief_ms, "steps_per_s": 1e3 / per_step_ms}


def ingest_line(per_s: float) -> str:
    return f"learner ingest in process: {per_s:,.0f} transitions/s (decode, validate, stage, commit)"


def capacity_line(cfg: Config, cap: dict[str, float]) -> str:
    return (
        f"learner training capacity: Q update {cap['q_update_ms']:.2f} ms (batch {cfg.training.batch_size}), "
        f"belief update {cap['belief_update_ms']:.0f} ms per 100-step episode -> {cap['steps_per_s']:.0f} env "
        f"steps/s at update-to-data {cfg.training.update_to_data}"
    )


def ingest_over_ray(cfg: Config, chunks_n: int) -> float:
    """Transitions/s of chunks sent by this driver to a learner actor (max_in_flight outstanding)."""
    from distributed.ray_learner import LearnerActor

    learner = LearnerActor.remote(cfg, "mcts-offline", None, None)  # type: ignore[attr-defined]
    ray.get(learner.register.remote(0))
    chunks, _ = fake_episode(cfg, cfg.distributed.chunk_size, 1)
    blob = encode(chunks[0], Source(0, 0, 0))
    in_flight: list[Any] = []
    t0 = time.perf_counter()
    for _ in range(chunks_n):
        if len(in_flight) >= cfg.distributed.max_in_flight:
            _, in_flight = ray.wait(in_flight, num_returns=1)
        in_flight.append(learner.ingest.remote(blob))
    ray.get(in_flight)
    dt = time.perf_counter() - t0
    ray.kill(learner)
    return chunks_n * len(chunks[0]) / dt


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--config", type=Path, default=ROOT / "configs" / "default.yaml")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--warmup", type=float, default=20.0)
    p.add_argument("--cpus", type=int, default=2)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    only = p.add_mutually_exclusive_group()
    only.add_argument("--training-only", action="store_true", help="only the 1- and 2-actor runs with training")
    only.add_argument("--learner-only", action="store_true", help="only the learner: ingest and training capacity")
    args = p.parse_args()
    cfg, init = new_run_config(
        args.config, ["training.probe_every_steps=0", "training.online_steps=100000000", *args.set]
    )
    if args.learner_only:
        local, cap = ingest_in_process(cfg, 20), learner_capacity(cfg)
        print(ingest_line(local))
        print(capacity_line(cfg, cap))
        print(json.dumps({"ingest_per_s": local, **cap}))
        return
    connect(None, args.cpus)
    try:
        full = "mcts-dqn-online-ego"
        one = throughput(cfg, init, 1, args.seconds, args.warmup, full)
        print(f"1 actor : {one['steps_per_s']:.1f} env steps/s (training included)")
        two = throughput(cfg, init, 2, args.seconds, args.warmup, full)
        print(
            f"2 actors: {two['steps_per_s']:.1f} env steps/s = {two['steps_per_s'] / one['steps_per_s']:.2f} x one; "
            f"steps per actor {two['per_actor']}; staleness median {two['staleness_median']}; "
            f"publish -> held {two['publish_ms']:.0f} ms median; pull itself {two['pull_ms']:.1f} ms; "
            f"sends that waited {two['waited']}; dropped {two['dropped']}"
        )
        if args.training_only:
            print(json.dumps({"steps_per_s_1": one["steps_per_s"], "steps_per_s_2": two["steps_per_s"]}))
            return
        # the same without training (the learner only ingests): how the actors alone scale
        bare = {n: throughput(cfg, init, n, args.seconds, args.warmup, "mcts-offline")["steps_per_s"] for n in (1, 2)}
        print(
            f"without training: 1 actor {bare[1]:.1f}, 2 actors {bare[2]:.1f} env steps/s = {bare[2] / bare[1]:.2f} x"
        )
        local = ingest_in_process(cfg, 20)
        print(ingest_line(local))
        pub = publish_cost_ms(cfg)
        print(f"publishing one weight version (state_dict copy + msgpack encoding): {pub:.1f} ms")
        remote = ingest_over_ray(cfg, 2000)
        print(f"learner ingest over Ray: {remote:,.0f} transitions/s (chunks of {cfg.distributed.chunk_size})")
        cap = learner_capacity(cfg)
        serves = cap["steps_per_s"] / (one["steps_per_s"])
        print(f"{capacity_line(cfg, cap)}: about {serves:.0f} actors of the speed above")
    finally:
        ray.shutdown()
    print(
        json.dumps(
            {
                "steps_per_s_1": one["steps_per_s"],
                "steps_per_s_2": two["steps_per_s"],
                "scaling": two["steps_per_s"] / one["steps_per_s"],
                "steps_per_s_1_no_training": bare[1],
                "steps_per_s_2_no_training": bare[2],
                "ingest_per_s": local,
                "ingest_over_ray_per_s": remote,
                "publish_ms": two["publish_ms"],
                "pull_ms": two["pull_ms"],
                "publish_encode_ms": pub,
                "staleness_median": two["staleness_median"],
                "learner_capacity_steps_per_s": cap["steps_per_s"],
                "actors_per_learner": serves,
            }
        )
    )


if __name__ == "__main__":
    main()
