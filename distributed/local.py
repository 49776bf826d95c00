"""Online learning in one process (no Ray): one actor and the learner, interleaved as in Algorithm 2.

Every environment step hands its transition to the learner, which runs the Q updates the
update-to-data ratio allows; every finished episode feeds the hindsight belief update and then
publishes a new weight version to the actor. Checkpoints hold everything needed to continue
exactly: weights, optimizers, schedulers, replay, counters and every RNG state.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from actors.expert import ExpertCache
from actors.online_actor import EpisodeStats
from common.config import Config
from common.experience import Transitions
from common.variants import Variant
from distributed.builder import build_actor, build_learner, build_pool
from distributed.probe import Probe, record_probe
from learner.models.networks import InferenceSettings
from learner.online import epsilon_at

RECENT = 20  # episodes in the running success / reward averages


@dataclass
class Progress:
    env_steps: int = 0
    episodes: int = 0
    recent_success: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT))
    recent_reward: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT))

    def state(self) -> dict[str, Any]:
        return {
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "recent_success": list(self.recent_success),
            "recent_reward": list(self.recent_reward),
        }

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> Progress:
        p = cls(s["env_steps"], s["episodes"])
        p.recent_success.extend(s["recent_success"])
        p.recent_reward.extend(s["recent_reward"])
        return p


class LocalRunner:
    def __init__(
        self, cfg: Config, variant: Variant, out: Path, init: Path | None = None, progress: bool = True
    ) -> None:
        self.cfg, self.variant, self.out, self.show = cfg, variant, out, progress
        # one intra-op thread: the actor's batch-1 inference and the learner's small updates gain
        # nothing from more, and extra threads contend with other processes on a small machine
        InferenceSettings(threads=1).apply()
        self.learner = build_learner(cfg, variant, init)
        self.actor = build_actor(cfg, variant, self.learner.net, seed=cfg.seed + 1)
        self.actor.update(*self.learner.publish())
        cache = ExpertCache(cfg.scenario)
        self.pool = build_pool(cfg, cache)
        self.probe = Probe(cfg, variant, self.actor.agent.net, cache) if cfg.training.probe_every_steps else None
        self.rng = np.random.default_rng(cfg.seed + 2)
        self.progress = Progress()
        self.writer: SummaryWriter | None = None
        self._last_q: dict[str, float] = {}

    # ---- checkpoints -------------------------------------------------------------------------
    @property
    def last_path(self) -> Path:
        return self.out / "checkpoints" / "last.pt"

    def save(self) -> Path:
        extra = {
            "actor": {"rng": self.actor.agent.rng.bit_generator.state, "version": self.actor.version},
            "runner": {"rng": self.rng.bit_generator.state, "progress": self.progress.state()},
            "torch_rng": torch.get_rng_state(),
        }
        return self.learner.save(self.last_path, extra)

    def restore(self, path: Path) -> None:
        state = self.learner.restore(path)
        if "runner" not in state:
            raise ValueError(f"{path} was written by a Ray run; resume it without --local")
        # checkpoints are written right after a publish, so the actor held the learner's weights
        pulled = self.learner.get_weights(0)
        assert pulled is not None
        self.actor.agent.version = 0
        self.actor.update(*pulled)
        self.actor.agent.rng.bit_generator.state = state["actor"]["rng"]
        self.rng.bit_generator.state = state["runner"]["rng"]
        self.progress = Progress.from_state(state["runner"]["progress"])
        torch.set_rng_state(state["torch_rng"])

    # ---- the loop ----------------------------------------------------------------------------
    def _on_transition(self, t: Transitions) -> None:
        self.learner.add_transitions(t)
        self.progress.env_steps += len(t)
        metrics = self.learner.step()
        if metrics:
            self._last_q = metrics

    def run_episode(self) -> tuple[EpisodeStats, dict[str, float]]:
        scenario = self.pool.draw(self.rng)
        eps = epsilon_at(self.cfg, self.progress.env_steps)
        stats, buffer = self.actor.run_episode(scenario, eps, self._on_transition)
        metrics = dict(self.learner.add_episode(buffer))
        if self.variant.train_q or self.variant.train_belief:
            self.learner.publish()
            pulled = self.learner.get_weights(self.actor.version)
            if pulled is not None:
                self.actor.update(*pulled)
        p = self.progress
        p.episodes += 1
        p.recent_success.append(float(stats.success))
        p.recent_reward.append(stats.reward)
        metrics.update(self._last_q)
        metrics.update(epsilon=eps, reward=stats.reward, success=float(stats.success), steps=stats.steps)
        return stats, metrics

    def run_probe(self) -> dict[str, float]:
        """Probe the actor's current weights; TensorBoard `probe/*` and one line of probes.jsonl."""
        assert self.probe is not None and self.writer is not None
        found = self.probe.run()
        record_probe(self.writer, self.out, self.progress.env_steps, self.progress.episodes, found)
        return found

    def run(self, max_episodes: int | None = None) -> Path:
        """Train until training.online_steps (or max_episodes more episodes); checkpoint periodically."""
        total = self.cfg.training.online_steps
        self.writer = SummaryWriter(str(self.out / "tb"))
        bar = tqdm(total=total, initial=min(self.progress.env_steps, total), unit="step", disable=not self.show)
        last_save = time.monotonic()
        done_here = 0
        if self.probe is not None and self.progress.env_steps == 0:
            self.run_probe()
        while self.progress.env_steps < total and (max_episodes is None or done_here < max_episodes):
            before = self.progress.env_steps
            stats, metrics = self.run_episode()
            done_here += 1
            for k, v in metrics.items():
                self.writer.add_scalar(f"train/{k}", v, self.progress.env_steps)
            p = self.progress
            bar.update(min(p.env_steps, total) - min(before, total))
            bar.set_postfix(
                episodes=p.episodes,
                success=f"{np.mean(p.recent_success):.2f}",
                reward=f"{np.mean(p.recent_reward):.1f}",
                eps=f"{metrics['epsilon']:.2f}",
            )
            if self.probe is not None and self.probe.due(before, p.env_steps):
                self.run_probe()
            if time.monotonic() - last_save > self.cfg.distributed.checkpoint_every_s:
                self.save()
                last_save = time.monotonic()
        bar.close()
        self.writer.close()
        return self.save()
