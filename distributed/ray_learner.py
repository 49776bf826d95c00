"""The learner as a Ray actor: `LearnerService` behind two concurrency groups.

Ingest, registration and checkpoints run one at a time in the default group (the learner's state
changes only there); `poll` and `status` answer from a second group, so an actor asking for
weights never waits behind a training step. Each weight version is `ray.put` once; `poll` hands
out its reference only to actors holding an older version.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import ray

from common.config import Config
from common.variants import get_variant
from distributed.builder import build_learner
from distributed.driver import Progress
from distributed.learner_service import LearnerService


@ray.remote(concurrency_groups={"io": 2})  # type: ignore[call-overload]
class LearnerActor:
    def __init__(self, cfg: Config, variant: str, init: str | None, resume: str | None) -> None:
        from learner.models.networks import InferenceSettings

        InferenceSettings(threads=cfg.distributed.learner_threads).apply()
        self.service = LearnerService(cfg, build_learner(cfg, get_variant(variant), Path(init) if init else None))
        self.resumed: dict[str, Any] = {}
        if resume is not None:
            self.resumed = self.service.restore(Path(resume))
        self._latest: tuple[int, Any] = (0, None)
        self._put()

    def _put(self) -> None:
        s = self.service
        if s.version != self._latest[0]:
            self._latest = (s.version, ray.put(s.weights_blob))

    def ready(self) -> dict[str, Any]:
        """The driver's extra state stored in the checkpoint this learner resumed from ({} if none),
        and the counters it restored."""
        if not self.resumed:
            return {}
        s = self.service.status()
        return {
            "driver": Progress.from_checkpoint(self.resumed).state(),
            "restored": {k: s[k] for k in ("env_steps", "version", "updates", "replay", "accepted", "dropped")},
        }

    def register(self, actor: int) -> int:
        return self.service.register(actor)

    def ingest(self, blob: bytes) -> bool:
        ok = self.service.ingest(blob)
        self._put()
        return ok

    def save(self, path: str, extra: dict[str, Any] | None = None) -> str:
        return str(self.service.save(Path(path), extra))

    def keep_weights_in(self, folder: str) -> None:
        self.service.keep_weights_in(Path(folder))

    @ray.method(concurrency_group="io")
    def stop(self) -> None:
        """From now on `poll` tells every actor to stop after its episode."""
        self.service.stop_requested = True

    @ray.method(concurrency_group="io")
    def poll(self, have_version: int) -> dict[str, Any]:
        """What an actor needs between steps: stop?, epsilon, and newer weights (a reference) if any."""
        version, ref = self._latest
        s = self.service
        out: dict[str, Any] = {"stop": s.done(), "epsilon": s.epsilon(), "version": version}
        if version > have_version:
            out["weights"] = [ref]  # in a list, so Ray hands over the reference, not the bytes
        return out

    @ray.method(concurrency_group="io")
    def status(self) -> dict[str, Any]:
        """The service's counters, and the episodes finished since the last call."""
        return {**self.service.status(), "episodes": self.service.drain_episodes()}
