"""A rollout actor on Ray: one simulator, the planner and frozen weights, streaming to the learner.

On (re)start it registers with the learner, which hands it a new incarnation number (so whatever
a dead predecessor staged is discarded), and pulls the latest weights. It then plays episodes
until the learner says the run is done: transitions go out in chunks of `chunk_size`, then the
episode's prediction buffer (the learner's commit point), then the episode's statistics. At most
`max_in_flight` sends are unacknowledged; past that the actor waits, and counts that it did.
Weights are pulled only when newer: asked for at every step without waiting for the answer.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import ray
import torch

from actors.expert import ExpertCache
from actors.online_actor import OnlineActor
from actors.scenario_pool import ScenarioPool
from common.config import Config
from common.experience import Transitions
from common.variants import get_variant
from distributed.builder import build_actor, build_pool
from distributed.codec import Source, Weights, decode, encode
from distributed.stream import EpisodeStream
from learner.models.networks import InferenceSettings, Networks


def _get(refs: Any) -> Any:
    """ray.get, untyped: its overloads cannot tell one reference from a list of them here."""
    return ray.get(refs)


class RolloutWorker:
    def __init__(self, cfg: Config, variant: str, index: int, learner_name: str) -> None:
        InferenceSettings(threads=1).apply()
        # the learner by name, not by handle: a handle argument would live in the object store,
        # and a restart needs its constructor arguments to still be there
        self.cfg, self.index = cfg, index
        self.learner: Any = ray.get_actor(learner_name)
        self.incarnation = int(_get(self.learner.register.remote(index)))
        seed = int(np.random.SeedSequence([cfg.seed, index, self.incarnation]).generate_state(1)[0])
        self.actor: OnlineActor = build_actor(cfg, get_variant(variant), Networks(cfg), seed=seed)
        self.pool: ScenarioPool = build_pool(cfg, ExpertCache(cfg.scenario))
        self.rng: np.random.Generator = np.random.default_rng(seed)
        self.in_flight: list[Any] = []
        self.episode: int = 0
        self.counters: dict[str, int] = {
            "sent": 0,
            "transitions_sent": 0,
            "waited": 0,
            "rejected_acks": 0,
            "env_steps": 0,
            "weight_pulls": 0,
        }
        self.publish_ms: list[float] = []
        """Per weight load: ms from the learner's publish to this actor holding it."""
        self.pull_ms: list[float] = []
        """Per weight load: ms of the pull itself (ask, fetch, decode, load)."""
        self.versions_seen: list[int] = []
        self._stop: bool = False
        self._epsilon: float = 1.0
        self._poll: tuple[Any, float] | None = None
        self.sync()

    # ---- weights -----------------------------------------------------------------------------
    def sync(self) -> None:
        """Ask the learner for the run state and wait; load its weights if they are newer than ours."""
        t0 = time.perf_counter()
        self._apply(_get(self.learner.poll.remote(self.actor.version)), t0)

    def sync_nowait(self) -> None:
        """Step-boundary sync without blocking: collect the last poll if it has answered, else
        leave it; keep one poll outstanding. Newer weights are picked up a step or two after
        they are published, and a step never waits for the learner."""
        if self._poll is not None:
            done, _ = ray.wait([self._poll[0]], timeout=0)
            if not done:
                return
            self._apply(_get(self._poll[0]), self._poll[1])
        self._poll = (self.learner.poll.remote(self.actor.version), time.perf_counter())

    def _apply(self, reply: dict[str, Any], t0: float) -> None:
        self._stop, self._epsilon = reply["stop"], reply["epsilon"]
        if "weights" in reply:
            w = decode(_get(reply["weights"][0]))
            assert isinstance(w, Weights)
            if self.actor.update({k: torch.from_numpy(v) for k, v in w.arrays.items()}, w.version):
                self.counters["weight_pulls"] += 1
                self.publish_ms.append((time.time() - w.published_at) * 1e3)
                self.pull_ms.append((time.perf_counter() - t0) * 1e3)
                self.versions_seen.append(w.version)

    # ---- sending with backpressure -----------------------------------------------------------
    def _send(self, payload: Any) -> None:
        blob = encode(payload, Source(self.index, self.incarnation, self.episode))
        if self.in_flight:
            done, self.in_flight = ray.wait(self.in_flight, num_returns=len(self.in_flight), timeout=0)
            self._acks(done)
        if len(self.in_flight) >= self.cfg.distributed.max_in_flight:
            self.counters["waited"] += 1
            done, self.in_flight = ray.wait(self.in_flight, num_returns=1)
            self._acks(done)
        self.in_flight.append(self.learner.ingest.remote(blob))
        self.counters["sent"] += 1
        if isinstance(payload, Transitions):
            self.counters["transitions_sent"] += len(payload)

    def _acks(self, refs: list[Any]) -> None:
        self.counters["rejected_acks"] += sum(not ok for ok in _get(refs))

    def flush(self) -> None:
        self._acks(self.in_flight)
        self.in_flight = []

    # ---- the loop ----------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Play episodes until the learner says stop; returns this actor's counters."""
        while not self._stop:
            self.play_episode()
            self.sync()
        self.flush()
        return self.report()

    def play_episode(self) -> None:
        stream = EpisodeStream(self.cfg.distributed.chunk_size, self._send)
        t0 = time.perf_counter()
        scenario = self.pool.draw(self.rng)
        stats, buffer = self.actor.run_episode(scenario, self._epsilon, stream.transition, self.sync_nowait)
        elapsed = time.perf_counter() - t0
        self.counters["env_steps"] += stats.steps
        stream.finish(
            buffer,
            lambda: {
                "episode_reward": stats.reward,
                "success": float(stats.success),
                "steps": float(stats.steps),
                "epsilon": self._epsilon,
                "version": float(self.actor.version),
                "steps_per_s": stats.steps / max(elapsed, 1e-9),
                "waited": float(self.counters["waited"]),
                "in_flight": float(len(self.in_flight)),
                "publish_ms": float(np.median(self.publish_ms)) if self.publish_ms else -1.0,
                "incarnation": float(self.incarnation),
                "transitions_sent": float(self.counters["transitions_sent"]),
                "pid": float(os.getpid()),
            },
        )
        self.episode += 1

    def report(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "incarnation": self.incarnation,
            "node": ray.get_runtime_context().get_node_id(),
            "version": self.actor.version,
            "episodes": self.episode,
            "versions_seen": list(self.versions_seen),
            "publish_ms": list(self.publish_ms),
            "pull_ms": list(self.pull_ms),
            **self.counters,
        }
