"""The learner's side of the wire: validate, stage, commit, train, publish. No Ray in here.

Every message is decoded and checked whole (codec limits and schema, then this config's sizes)
before anything touches the learner; a bad one is counted, logged and dropped. Transitions are
staged per (actor, incarnation, episode) and enter replay only when that episode's prediction
buffer arrives, so an actor that dies mid-episode leaves nothing half-applied: when its restarted
incarnation registers, the staged part is discarded and counted. Data acted on by weights more
than `max_staleness` versions old is dropped and counted. The Ray actor in `ray_learner` wraps
this class; tests and the fuzz test drive it directly.
"""

from __future__ import annotations

import logging
import re
import time
from collections import Counter, deque
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.config import Config
from common.experience import EpisodeBuffer, Transitions
from common.layout import NUM_OPTIONS
from distributed.codec import CodecError, Envelope, Limits, Source, Weights, decode_envelope, encode
from learner.models.anchor import anchor_shape
from learner.online import Learner, epsilon_at

log = logging.getLogger(__name__)
STALENESS_WINDOW = 10_000  # recent transitions behind the reported staleness median
STALE = "stale (acted on weights too old)"
PARTIAL = "partial episode of a dead incarnation"
STOPPED = "staged when the learner stopped"
TRANSITION_DROPS = (STALE, PARTIAL, STOPPED)
"""Drop reasons counted in transitions (the others count messages or episode buffers)."""


KEPT = re.compile(r"step-(\d+)\.pt")
"""The name of a run's weights kept at an env step (`kept_path`)."""


def kept_path(folder: Path, step: int) -> Path:
    """Where a run keeps its weights at env step `step` of `training.keep_steps`."""
    return folder / f"step-{step}.pt"


def kept_weights(folder: Path) -> list[tuple[int, Path]]:
    """The weights a run kept in `folder`, (step, path) in step order."""
    return sorted((int(m.group(1)), p) for p in folder.glob("step-*.pt") if (m := KEPT.fullmatch(p.name)))


def transitions_dropped(dropped: dict[str, int]) -> int:
    """Received transitions that are not in replay and never will be: the transition-counted drops."""
    return sum(n for reason, n in dropped.items() if reason in TRANSITION_DROPS)


class LearnerService:
    def __init__(self, cfg: Config, learner: Learner) -> None:
        d = cfg.distributed
        self.cfg, self.learner = cfg, learner
        self.limits = Limits(int(d.max_message_mb * 2**20), int(d.max_array_mb * 2**20), d.max_rows)
        self.incarnations: dict[int, int] = {}
        self.staged: dict[tuple[int, int, int], list[Transitions]] = {}
        self.rejected: Counter[str] = Counter()
        """Messages refused whole, by reason."""
        self.dropped: Counter[str] = Counter()
        """Transitions (or episodes) received intact but not used, by reason."""
        self.accepted = Counter({"transitions": 0, "episodes": 0, "messages": 0})
        self.accepted_by_actor: Counter[int] = Counter()
        """Transitions committed to replay, by rollout actor."""
        self.env_steps = 0
        """Transitions received from live incarnations, used or not: the run's clock."""
        self.staleness: deque[int] = deque(maxlen=STALENESS_WINDOW)
        self.episodes: list[dict[str, float]] = []
        """Finished episodes' statistics since the last `drain_episodes`."""
        self.actor_stats: dict[int, dict[str, float]] = {}
        self.last_metrics: dict[str, float] = {}
        self.stop_requested = False
        self.weights_blob, self.published_at = b"", 0.0
        self.publish()
        self._keep_in: Path | None = None
        self._keep_next: list[int] = []

    # ---- actors ------------------------------------------------------------------------------
    def register(self, actor: int) -> int:
        """A (re)started rollout actor announces itself; returns its incarnation number."""
        incarnation = self.incarnations.get(actor, -1) + 1
        self._retire(actor, incarnation)
        return incarnation

    def _retire(self, actor: int, incarnation: int) -> None:
        """Make `incarnation` the actor's current one, discarding what older ones staged."""
        self.incarnations[actor] = incarnation
        for key in [k for k in self.staged if k[0] == actor and k[1] < incarnation]:
            self.dropped[PARTIAL] += sum(len(t) for t in self.staged.pop(key))

    @property
    def version(self) -> int:
        return self.learner.counters.version

    def epsilon(self) -> float:
        return epsilon_at(self.cfg, self.env_steps)

    def done(self) -> bool:
        return self.stop_requested or self.env_steps >= self.cfg.training.online_steps

    # ---- ingest ------------------------------------------------------------------------------
    def ingest(self, blob: bytes) -> bool:
        """Apply one message whole, or reject it (counted, logged); never raises on bad input."""
        try:
            env = decode_envelope(blob, self.limits)
            self._check_sizes(env)
        except CodecError as exc:
            self.rejected[str(exc)[:120]] += 1
            log.warning("rejected a message: %s", exc)
            return False
        src = env.source
        current = self.incarnations.get(src.actor)
        if current is None or src.incarnation < current:
            # an unregistered sender, or a message of an incarnation already replaced: counted in
            # transitions, or as a message when it carries none (an episode buffer, stats)
            rows = self._rows(env)
            if rows:
                self.dropped["unregistered or replaced incarnation"] += rows
            else:
                self.dropped["messages of an unregistered or replaced incarnation"] += 1
            return False
        if src.incarnation > current:
            self._retire(src.actor, src.incarnation)
        self.accepted["messages"] += 1
        if isinstance(env.payload, Transitions):
            self._stage(src, env.payload)
        elif isinstance(env.payload, EpisodeBuffer):
            self._commit(src, env.payload)
        elif isinstance(env.payload, dict):
            self.actor_stats[src.actor] = env.payload
            if "episode_reward" in env.payload:
                self.episodes.append({**env.payload, "actor": float(src.actor)})
        return True

    def _check_sizes(self, env: Envelope) -> None:
        """What the codec cannot know: this config's sizes, and option indices in range."""
        o, m = self.cfg.observation, self.cfg.model
        p = env.payload
        if isinstance(p, Transitions):
            if p.z.shape[1] != m.hidden_dim:
                raise CodecError(f"transitions: latent size {p.z.shape[1]}, the model's is {m.hidden_dim}")
            if len(p) and (p.action.min() < 0 or p.action.max() >= NUM_OPTIONS):
                raise CodecError(f"transitions: option index outside [0, {NUM_OPTIONS})")
            if not (np.isfinite(p.z).all() and np.isfinite(p.z_next).all() and np.isfinite(p.reward).all()):
                raise CodecError("transitions: non-finite values")
        elif isinstance(p, EpisodeBuffer):
            want = (o.num_tracked, m.hidden_dim, m.ego_plan_steps, *anchor_shape(self.cfg), o.future_steps)
            got = (p.z.shape[1], p.z.shape[2], p.ego_plan.shape[2], *p.anchor.shape[2:4], p.futures.shape[2])
            if got != want:
                raise CodecError(
                    "episode: (tracked, latent, plan steps, anchors, anchor points, future steps) = "
                    f"{got}, expected {want}"
                )
            lanes = (p.lane_index.shape[1], p.lanes.shape[1])
            if lanes != (o.num_polylines, o.waypoints):
                raise CodecError(
                    f"episode: (polyline slots, waypoints) = {lanes}, expected {(o.num_polylines, o.waypoints)}"
                )
            if not all(np.isfinite(a).all() for a in (p.z, p.ego_plan, p.anchor, p.pose, p.futures, p.lanes)):
                raise CodecError("episode: non-finite values")
        elif isinstance(p, Weights):
            raise CodecError("weights: the learner publishes weights, it does not accept them")

    @staticmethod
    def _rows(env: Envelope) -> int:
        return len(env.payload) if isinstance(env.payload, Transitions) else 0

    def _stage(self, src: Source, t: Transitions) -> None:
        self.env_steps += len(t)
        lag = self.version - t.version
        self.staleness.extend(lag.tolist())
        fresh = lag <= self.cfg.distributed.max_staleness
        if not fresh.all():
            self.dropped[STALE] += int((~fresh).sum())
            t = t.take(fresh)
        if len(t):
            self.staged.setdefault((src.actor, src.incarnation, src.episode), []).append(t)

    def _commit(self, src: Source, ep: EpisodeBuffer) -> None:
        parts = self.staged.pop((src.actor, src.incarnation, src.episode), [])
        if parts:
            chunk = Transitions.concat(parts)
            self.learner.add_transitions(chunk)
            self.accepted["transitions"] += len(chunk)
            self.accepted_by_actor[src.actor] += len(chunk)
            self.last_metrics.update(self.learner.step())
        if self.version - ep.version > self.cfg.distributed.max_staleness:
            self.dropped["stale episode buffer"] += 1
        else:
            self.last_metrics.update(self.learner.add_episode(ep))
            self.accepted["episodes"] += 1
        self._unpublished += 1
        if self._unpublished >= self.cfg.distributed.publish_every_episodes:
            self.publish()
        self._keep()

    # ---- the kept series ---------------------------------------------------------------------
    def keep_weights_in(self, folder: Path) -> None:
        """From now on keep the weights at each of `training.keep_steps` that the run's clock has
        not passed and `folder` does not hold yet (`kept_path`), the first time the clock reaches
        it: step 0's at once in a fresh run."""
        self._keep_in = folder
        steps = sorted(set(self.cfg.training.keep_steps))
        self._keep_next = [n for n in steps if n >= self.env_steps and not kept_path(folder, n).exists()]
        self._keep()

    def _keep(self) -> None:
        while self._keep_in is not None and self._keep_next and self.env_steps >= self._keep_next[0]:
            self.learner.save_weights(kept_path(self._keep_in, self._keep_next.pop(0)), self.env_steps)

    # ---- weights -----------------------------------------------------------------------------
    def publish(self) -> int:
        """A new weight version, encoded once for every actor that asks."""
        return self._encode(*self.learner.publish())

    def _encode(self, weights: dict[str, torch.Tensor], version: int) -> int:
        self._unpublished = 0
        self.published_at = time.time()
        arrays = {k: v.numpy() for k, v in weights.items()}
        self.weights_blob = encode(Weights(arrays, version, self.published_at))
        return version

    # ---- reporting and state -----------------------------------------------------------------
    @property
    def staged_transitions(self) -> int:
        return sum(len(t) for parts in self.staged.values() for t in parts)

    def drain_episodes(self) -> list[dict[str, float]]:
        out, self.episodes = self.episodes, []
        return out

    def status(self) -> dict[str, Any]:
        c = self.learner.counters
        return {
            "env_steps": self.env_steps,
            "online_steps": self.cfg.training.online_steps,
            "version": c.version,
            "updates": c.updates,
            "belief_updates": c.belief_updates,
            "replay": len(self.learner.replay),
            "accepted": dict(self.accepted),
            "accepted_by_actor": dict(self.accepted_by_actor),
            "rejected": sum(self.rejected.values()),
            "rejected_reasons": dict(self.rejected),
            "dropped": dict(self.dropped),
            "staged": self.staged_transitions,
            "staleness_median": float(np.median(self.staleness)) if self.staleness else None,
            "incarnations": dict(self.incarnations),
            "actors": {k: dict(v) for k, v in self.actor_stats.items()},
            "metrics": dict(self.last_metrics),
            "epsilon": self.epsilon(),
        }

    def state(self) -> dict[str, Any]:
        return {
            "env_steps": self.env_steps,
            "staged": self.staged_transitions,
            "accepted": dict(self.accepted),
            "rejected": dict(self.rejected),
            "dropped": dict(self.dropped),
            "incarnations": {str(k): v for k, v in self.incarnations.items()},
        }

    def load_state(self, s: dict[str, Any]) -> None:
        self.env_steps = int(s["env_steps"])
        self.accepted = Counter(s["accepted"])
        self.rejected, self.dropped = Counter(s["rejected"]), Counter(s["dropped"])
        # restarted actors register again and get incarnations above the stored ones
        self.incarnations = {int(k): int(v) for k, v in s["incarnations"].items()}

    def save(self, path: Path, extra: dict[str, Any] | None = None) -> Path:
        """Learner state plus this service's counters; staged partial episodes are not kept."""
        return self.learner.save(path, {"service": self.state(), "torch_rng": torch.get_rng_state(), **(extra or {})})

    def restore(self, path: Path) -> dict[str, Any]:
        state = self.learner.restore(path)
        if "service" not in state:
            raise ValueError(
                f"{path} has no learner-service state (a local run of an older version); it cannot be resumed"
            )
        self.load_state(state["service"])
        # transitions staged when the checkpoint was written belong to episodes that never commit
        # (their actors stopped with the learner): count them, so every received one is accounted for
        staged = int(state["service"].get("staged", 0))
        if staged:
            self.dropped[STOPPED] += staged
        restored = self.learner.get_weights(0)  # the version the checkpoint was written at, not a new one
        assert restored is not None
        self._encode(*restored)
        return state
