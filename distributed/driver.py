"""What both runners keep of a run beside the learner, in one place: the episode counters and their
checkpoint entry, the TensorBoard keys of episodes and learner metrics, and the probe schedule.
The local runner and the Ray driver differ only in how episodes reach the learner."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.tensorboard import SummaryWriter

from distributed.probe import next_probe_step, resume_probe_step

RECENT = 20
"""Episodes in the running success / reward averages."""
EPISODE_SCALARS = {"episode_reward": "reward", "success": "success", "epsilon": "epsilon", "steps": "steps"}
"""An episode's statistics and their TensorBoard names under `train/`."""


@dataclass
class Progress:
    """The run's episode counters (the env-step clock is the learner's); a checkpoint's `driver` entry."""

    episodes: int = 0
    recent_success: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT))
    recent_reward: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT))

    def add(self, episode: dict[str, float], writer: SummaryWriter, env_steps: int) -> None:
        """Count a finished episode (its `EPISODE_SCALARS`) and write them to TensorBoard."""
        self.episodes += 1
        self.recent_success.append(float(episode["success"]))
        self.recent_reward.append(float(episode["episode_reward"]))
        for k, name in EPISODE_SCALARS.items():
            writer.add_scalar(f"train/{name}", episode[k], env_steps)

    def postfix(self) -> dict[str, Any]:
        """The progress bar's running figures."""

        def mean(v: deque[float], fmt: str) -> str:
            return format(float(np.mean(v)), fmt) if v else "-"

        success, reward = mean(self.recent_success, ".2f"), mean(self.recent_reward, ".1f")
        return {"episodes": self.episodes, "success": success, "reward": reward}

    def state(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes,
            "recent_success": list(self.recent_success),
            "recent_reward": list(self.recent_reward),
        }

    @classmethod
    def from_checkpoint(cls, state: dict[str, Any]) -> Progress:
        """The counters a runner's checkpoint state holds: its `driver` entry (earlier releases kept
        a local run's under `runner.progress`), or a fresh run's."""
        return cls.from_state(state.get("driver") or state.get("runner", {}).get("progress"))

    @classmethod
    def from_state(cls, s: dict[str, Any] | None) -> Progress:
        """The counters a checkpoint's `driver` entry holds (none: a fresh run's)."""
        p = cls()
        if s:
            p.episodes = int(s["episodes"])
            p.recent_success.extend(s["recent_success"])
            p.recent_reward.extend(s["recent_reward"])
        return p


def log_learner(writer: SummaryWriter, metrics: dict[str, float], env_steps: int) -> None:
    """The learner's latest update metrics (TD loss, belief loss, ...) as `train/*`."""
    for k, v in metrics.items():
        writer.add_scalar(f"train/{k}", v, env_steps)


class ProbeSchedule:
    """When the greedy probes fall due: at step 0, then at each multiple of `probe_every_steps`; a
    resumed run probes at once when the probe due by its checkpoint was lost (`resume_probe_step`)."""

    def __init__(self, out: Path, every: int, restored_steps: int) -> None:
        self.every = every
        self.next = resume_probe_step(out, restored_steps, every) if every and restored_steps else 0

    def due(self, env_steps: int) -> bool:
        return bool(self.every) and env_steps >= self.next

    def started(self, env_steps: int) -> None:
        """A probe of the weights at `env_steps` started: the next falls due at the next multiple."""
        self.next = next_probe_step(env_steps, self.every)
