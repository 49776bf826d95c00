"""Task metrics over episodes: the one implementation used by evaluation, tests and benchmarks."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

PREDICTION_KEYS = ("minADE", "consistency", "score_accuracy")


class EpisodeLike(Protocol):
    success: bool
    steps: int
    reward: float
    log_divergence: float
    decision_ms: list[float]


def task_metrics(episodes: Sequence[EpisodeLike]) -> dict[str, Any]:
    """success_rate, task_time (mean steps), log_divergence (m), episode_reward, decision latency."""
    if not episodes:
        raise ValueError("no episodes to summarise")
    ms = np.concatenate([np.asarray(e.decision_ms, dtype=np.float64) for e in episodes])
    return {
        "episodes": len(episodes),
        "success_rate": float(np.mean([e.success for e in episodes])),
        "task_time": float(np.mean([e.steps for e in episodes])),
        "log_divergence": float(np.mean([e.log_divergence for e in episodes])),
        "episode_reward": float(np.mean([e.reward for e in episodes])),
        "decision_ms_median": float(np.median(ms)) if ms.size else None,
        "decision_ms_p95": float(np.percentile(ms, 95)) if ms.size else None,
    }
