"""Online learning on Ray: one learner actor, N rollout actors, and this driver watching them.

The learner is pinned to the driver's node, so its checkpoints land in the run directory the
user named. Rollout actors are spread over the cluster's nodes and restarted by Ray up to
`max_restarts` times, which also retries their `run` loop; the new incarnation re-registers and
re-syncs weights by itself. The driver turns the learner's status into the
progress bar and TensorBoard, checkpoints every `checkpoint_every_s`, on SIGINT / SIGTERM and at
the end, and stops with a clear message if the learner or the cluster goes away.
"""

from __future__ import annotations

import json
import signal
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from common.config import Config
from common.files import write_atomically
from common.variants import Variant
from distributed.driver import ProbeSchedule, Progress, log_learner
from distributed.probe import ProbeWorker, record_probe
from distributed.ray_learner import LearnerActor
from distributed.rollout import RolloutWorker


class RunStopped(RuntimeError):
    """The run could not go on (learner lost, cluster lost); the message says what and what was kept."""


class RayRunner:
    def __init__(
        self,
        cfg: Config,
        variant: Variant,
        out: Path,
        num_actors: int,
        init: Path | None = None,
        resume: Path | None = None,
        progress: bool = True,
        offline: Path | None = None,
    ) -> None:
        """`offline`: the offline model probes compare a belief variant with (default: `init`)."""
        d = cfg.distributed
        self.cfg, self.variant, self.out, self.show = cfg, variant, out, progress
        self.num_actors = num_actors
        need = num_actors * d.actor_num_cpus + d.learner_num_cpus
        have = float(ray.cluster_resources().get("CPU", 0.0))
        if need > have:
            # Ray would keep the extra actors pending forever; say so instead of hanging
            raise RunStopped(
                f"{num_actors} rollout actors x {d.actor_num_cpus:g} CPU + learner {d.learner_num_cpus:g} CPU = "
                f"{need:g} CPUs, the cluster has {have:g}: add nodes, lower --num-actors or distributed.actor_num_cpus"
            )
        here = ray.get_runtime_context().get_node_id()
        self.learner_name = f"learner-{uuid.uuid4().hex[:12]}"
        self.learner = LearnerActor.options(  # type: ignore[attr-defined]
            name=self.learner_name,
            num_cpus=d.learner_num_cpus,
            scheduling_strategy=NodeAffinitySchedulingStrategy(node_id=here, soft=False),
        ).remote(cfg, variant.name, str(init) if init else None, str(resume) if resume else None)
        try:
            ready = ray.get(self.learner.ready.remote())
        except ray.exceptions.RayActorError as exc:
            raise RunStopped(f"the learner failed to start: {_cause(exc)}") from exc
        driver = ready.get("driver", {})
        self.restored: dict[str, Any] | None = ready.get("restored")
        if self.restored is not None:
            print(f"resumed {json.dumps(self.restored)}", file=sys.stderr)
        self.progress = Progress.from_state(driver or None)
        worker = ray.remote(RolloutWorker).options(
            # Ray's own fault tolerance: a dead actor is restarted and its `run` call retried on the
            # new incarnation (the loop is idempotent: it plays until the learner says stop)
            num_cpus=d.actor_num_cpus,
            max_restarts=d.max_restarts,
            max_task_retries=-1,
            scheduling_strategy="SPREAD",
        )
        self.actors: list[Any] = [worker.remote(cfg, variant.name, i, self.learner_name) for i in range(num_actors)]
        self.lost: list[int] = []
        self.probe: Any = None
        every = cfg.training.probe_every_steps
        reference = offline or init
        if every:
            self.probe = (
                ray.remote(ProbeWorker)
                .options(num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(node_id=here, soft=False))
                .remote(cfg, variant.name, reference.read_bytes() if reference is not None else None)
            )
        restored_steps = int(self.restored["env_steps"]) if self.restored else 0
        self.schedule = ProbeSchedule(self.out, every, restored_steps)
        self._probe_pending: tuple[Any, int, int] | None = None
        self.reports: dict[int, dict[str, Any]] = {}
        self.status: dict[str, Any] = {}
        self._signal: int | None = None
        self.last_checkpoint: tuple[Path, float, int] | None = None

    @property
    def last_path(self) -> Path:
        return self.out / "checkpoints" / "last.pt"

    @property
    def episodes(self) -> int:
        return self.progress.episodes

    def save(self) -> Path:
        path = Path(ray.get(self.learner.save.remote(str(self.last_path), {"driver": self.progress.state()})))
        self.last_checkpoint = (path, time.time(), int(self.status.get("env_steps", 0)))
        return path

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self._signal = signum

    def request_stop(self) -> None:
        """End the run early but gracefully: actors finish their episode, report, and the run checkpoints."""
        ray.get(self.learner.stop.remote())

    # ---- the loop ----------------------------------------------------------------------------
    def run(self, on_status: Callable[[RayRunner, dict[str, Any]], None] | None = None) -> Path:
        """Until the learner has seen training.online_steps env steps; returns the final checkpoint."""
        d = self.cfg.distributed
        previous = [signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)]
        writer = SummaryWriter(str(self.out / "tb"))
        total = self.cfg.training.online_steps
        bar = tqdm(total=total, unit="step", disable=not self.show)
        ray.get(self.learner.keep_weights_in.remote(str(self.out / "checkpoints")))
        runs = {a.run.remote(): i for i, a in enumerate(self.actors)}
        last_save = last_tick = time.monotonic()
        last_steps, last_updates = None, 0
        try:
            while runs and self._signal is None:
                ready, _ = ray.wait(list(runs), num_returns=1, timeout=d.stats_every_s)
                for ref in ready:
                    self._finished(ref, runs)
                self.status = ray.get(self.learner.status.remote())
                now = time.monotonic()
                s = self.status
                rates = None
                if last_steps is not None and now > last_tick:
                    dt = now - last_tick
                    rates = ((s["env_steps"] - last_steps) / dt, (s["updates"] - last_updates) / dt)
                self._log(writer, s, rates)
                last_steps, last_updates, last_tick = s["env_steps"], s["updates"], now
                bar.update(min(s["env_steps"], total) - bar.n)
                bar.set_postfix(**self.progress.postfix(), version=s["version"], stale=s["staleness_median"])
                self._write_status(s)
                if self.probe is not None:
                    self._probe_tick(writer, s)
                if on_status is not None:
                    on_status(self, s)
                if now - last_save > d.checkpoint_every_s:
                    self.save()
                    last_save = now
            if self._probe_pending is not None and self._signal is None:
                self._probe_collect(writer, wait=True)
            path = self.save()
        except ray.exceptions.RayActorError as exc:  # rollout actors' errors are handled in _finished
            self._abandon()
            raise RunStopped(f"the learner died: {_cause(exc)}. {self._kept()}") from exc
        except (ray.exceptions.RaySystemError, ConnectionError) as exc:
            raise RunStopped(f"lost the connection to the Ray cluster: {exc}. {self._kept()}") from exc
        finally:
            bar.close()
            writer.close()
            for s_, handler in zip((signal.SIGINT, signal.SIGTERM), previous, strict=True):
                signal.signal(s_, handler)
        if self._signal is not None:
            print(f"stopped by signal {self._signal}; checkpoint {path}", file=sys.stderr)
            self._abandon()
        return path

    def _probe_tick(self, writer: SummaryWriter, s: dict[str, Any]) -> None:
        """Start a probe of the latest weights when training crosses the next multiple of
        probe_every_steps (one at a time, on the probe actor, without waiting), and record the
        one in flight when it has finished."""
        if self._probe_pending is not None:
            self._probe_collect(writer, wait=False)
        if self._probe_pending is None and self.schedule.due(s["env_steps"]):
            reply = ray.get(self.learner.poll.remote(0))
            self._probe_pending = (self.probe.run.remote(reply["weights"][0]), s["env_steps"], self.episodes)
            self.schedule.started(s["env_steps"])

    def _probe_collect(self, writer: SummaryWriter, wait: bool) -> None:
        assert self._probe_pending is not None
        ref, steps, episodes = self._probe_pending
        if wait or ray.wait([ref], timeout=0)[0]:
            found = ray.get(ref)
            record_probe(writer, self.out, steps, episodes, {k: float(v) for k, v in found.items()})
            self._probe_pending = None

    def _write_status(self, s: dict[str, Any]) -> None:
        """runs/NAME/status.json: the learner's latest counters, for people and scripts watching a run."""
        text = json.dumps({k: v for k, v in s.items() if k != "episodes"}, default=str)
        write_atomically(self.out / "status.json", lambda tmp: tmp.write_text(text))

    def _abandon(self) -> None:
        for a in self.actors:
            ray.kill(a, no_restart=True)

    @property
    def deaths(self) -> list[int]:
        """Restarts per rollout actor: each incarnation after the first registered after a death."""
        inc = self.status.get("incarnations", {})
        return [int(inc.get(i, 0)) for i in range(self.num_actors)]

    def _finished(self, ref: Any, runs: dict[Any, int]) -> None:
        i = runs.pop(ref)
        try:
            self.reports[i] = ray.get(ref)
        except ray.exceptions.RayActorError as exc:
            # Ray retries `run` on every restart, so an error here means the restarts are used up
            self.lost.append(i)
            print(
                f"rollout actor {i} is gone after {self.cfg.distributed.max_restarts} restarts; going on "
                f"without it ({_cause(exc)})",
                file=sys.stderr,
            )

    def _log(self, writer: SummaryWriter, s: dict[str, Any], rates: tuple[float, float] | None) -> None:
        """Finished episodes and the learner's counters to TensorBoard; rates (env steps/s, updates/s)."""
        step = s["env_steps"]
        for ep in s["episodes"]:
            self.progress.add(ep, writer, step)
        log_learner(writer, s["metrics"], step)
        if rates is not None:
            writer.add_scalar("throughput/env_steps_per_s", rates[0], step)
            writer.add_scalar("throughput/learner_updates_per_s", rates[1], step)
        for i, a in s["actors"].items():
            writer.add_scalar(f"throughput/actor{i}_steps_per_s", a["steps_per_s"], step)
        if s["staleness_median"] is not None:
            writer.add_scalar("learner/staleness_median", s["staleness_median"], step)
        writer.add_scalar("learner/version", s["version"], step)
        writer.add_scalar("learner/replay", s["replay"], step)
        writer.add_scalar("wire/rejected", s["rejected"], step)
        writer.add_scalar("wire/dropped", sum(s["dropped"].values()), step)
        writer.add_scalar("wire/waited", sum(a.get("waited", 0.0) for a in s["actors"].values()), step)
        writer.add_scalar("wire/in_flight", sum(a.get("in_flight", 0.0) for a in s["actors"].values()), step)

    def _kept(self) -> str:
        if self.last_checkpoint is None:
            return "No checkpoint was written yet."
        path, at, steps = self.last_checkpoint
        return f"The last checkpoint is {path} ({time.time() - at:.0f} s ago, {steps} env steps); --resume {self.out}"


def _cause(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__
