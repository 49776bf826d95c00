"""Online learning in one process (no Ray): the Ray run with the transport removed.

One rollout actor and the same `LearnerService` the Ray learner actor wraps, called directly: the
actor's episode goes out through the same `EpisodeStream` (msgpack messages, validated by the
service), is staged until its prediction buffer arrives, then committed (replay, the Q updates the
update-to-data credit allows, the hindsight belief update, a weight version every
`publish_every_episodes`); the actor pulls newer weights between episodes. Checkpoints are the
Ray run's format plus this runner's RNG states, so a run continues exactly with `--resume`, and
either runner can resume the other's run.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from actors.expert import ExpertCache
from actors.online_actor import EpisodeStats
from common.config import Config
from common.experience import EpisodeBuffer, Transitions
from common.variants import Variant
from distributed.builder import build_actor, build_learner, build_networks, build_pool
from distributed.codec import Source, encode
from distributed.driver import ProbeSchedule, Progress, log_learner
from distributed.learner_service import LearnerService
from distributed.probe import Probe, record_probe
from distributed.stream import EpisodeStream
from learner.models.networks import InferenceSettings


class LocalRunner:
    ACTOR = 0  # the one rollout actor's index at the learner

    def __init__(
        self,
        cfg: Config,
        variant: Variant,
        out: Path,
        init: Path | None = None,
        progress: bool = True,
        offline: Path | None = None,
    ) -> None:
        """`init`: the checkpoint a new run starts from; `offline`: the offline model probes compare
        a belief variant with (default: `init`)."""
        self.cfg, self.variant, self.out, self.show = cfg, variant, out, progress
        # one intra-op thread: the actor's batch-1 inference and the learner's small updates gain
        # nothing from more, and extra threads contend with other processes on a small machine
        InferenceSettings(threads=1).apply()
        self.learner = build_learner(cfg, variant, init)
        self.service = LearnerService(cfg, self.learner)  # publishes version 1
        self.actor = build_actor(cfg, variant, self.learner.net, seed=cfg.seed + 1)
        self.incarnation = self.service.register(self.ACTOR)
        self._pull()
        cache = ExpertCache(cfg.scenario)
        self.pool = build_pool(cfg, cache)
        self.probe = None
        self.schedule = ProbeSchedule(out, cfg.training.probe_every_steps, 0)
        if cfg.training.probe_every_steps:
            reference = offline or init
            ref_net = build_networks(cfg, reference) if reference is not None else None
            self.probe = Probe(cfg, variant, self.actor.agent.net, cache, ref_net)
        self.rng = np.random.default_rng(cfg.seed + 2)
        self.progress = Progress()
        self.writer: SummaryWriter | None = None

    @property
    def env_steps(self) -> int:
        """Transitions the learner received: the run's clock, as in a Ray run."""
        return self.service.env_steps

    def _pull(self) -> None:
        """Load the learner's latest weight version into the actor if it is newer than the actor's."""
        pulled = self.learner.get_weights(self.actor.version)
        if pulled is not None:
            self.actor.update(*pulled)

    # ---- checkpoints -------------------------------------------------------------------------
    @property
    def last_path(self) -> Path:
        return self.out / "checkpoints" / "last.pt"

    def save(self) -> Path:
        extra = {
            "driver": self.progress.state(),
            "actor": {"rng": self.actor.agent.rng.bit_generator.state, "version": self.actor.version},
            "runner": {"rng": self.rng.bit_generator.state},
        }
        return self.service.save(self.last_path, extra)

    def restore(self, path: Path) -> None:
        state = self.service.restore(path)
        self.incarnation = self.service.register(self.ACTOR)
        # checkpoints are written between episodes, when the actor held the learner's weights
        self.actor.agent.version = 0
        self._pull()
        torch.set_rng_state(state["torch_rng"])
        self.progress = Progress.from_checkpoint(state)
        self.schedule = ProbeSchedule(self.out, self.cfg.training.probe_every_steps, self.env_steps)
        if "runner" not in state:
            print(f"note: {path} was written by a Ray run; this run's scenario order starts afresh", file=sys.stderr)
            return
        self.actor.agent.rng.bit_generator.state = state["actor"]["rng"]
        self.rng.bit_generator.state = state["runner"]["rng"]

    # ---- the loop ----------------------------------------------------------------------------
    def _send(self, payload: Transitions | EpisodeBuffer | dict[str, float]) -> None:
        blob = encode(payload, Source(self.ACTOR, self.incarnation, self.progress.episodes))
        if not self.service.ingest(blob):
            raise RuntimeError(f"the learner refused a message of its own actor: {self.service.status()}")

    def run_episode(self) -> EpisodeStats:
        """One episode through the learner; its statistics counted and logged."""
        assert self.writer is not None
        scenario = self.pool.draw(self.rng)
        eps = self.service.epsilon()
        stream = EpisodeStream(self.cfg.distributed.chunk_size, self._send)
        stats, buffer = self.actor.run_episode(scenario, eps, stream.transition)
        episode = {"episode_reward": stats.reward, "success": float(stats.success), "steps": float(stats.steps)}
        stream.finish(buffer, lambda: episode)
        self.service.drain_episodes()
        self._pull()
        self.progress.add({**episode, "epsilon": eps}, self.writer, self.env_steps)
        log_learner(self.writer, self.service.last_metrics, self.env_steps)
        return stats

    def probe_if_due(self) -> None:
        """Probe the actor's current weights where the schedule says; TensorBoard `probe/*` and one
        line of probes.jsonl."""
        if self.probe is None or not self.schedule.due(self.env_steps):
            return
        assert self.writer is not None
        self.schedule.started(self.env_steps)
        record_probe(self.writer, self.out, self.env_steps, self.progress.episodes, self.probe.run())

    def run(self, max_episodes: int | None = None) -> Path:
        """Train until training.online_steps (or max_episodes more episodes); checkpoint periodically."""
        total = self.cfg.training.online_steps
        self.writer = SummaryWriter(str(self.out / "tb"))
        bar = tqdm(total=total, initial=min(self.env_steps, total), unit="step", disable=not self.show)
        last_save = time.monotonic()
        done_here = 0
        self.service.keep_weights_in(self.out / "checkpoints")
        self.probe_if_due()  # at step 0, or one a resumed run lost
        while self.env_steps < total and (max_episodes is None or done_here < max_episodes):
            before = self.env_steps
            self.run_episode()
            done_here += 1
            bar.update(min(self.env_steps, total) - min(before, total))
            bar.set_postfix(**self.progress.postfix(), eps=f"{self.service.epsilon():.2f}")
            self.probe_if_due()
            if time.monotonic() - last_save > self.cfg.distributed.checkpoint_every_s:
                self.save()
                last_save = time.monotonic()
        bar.close()
        self.writer.close()
        return self.save()
