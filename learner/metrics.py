"""Task metrics over episodes: the one implementation used by evaluation, tests and benchmarks."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import torch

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


# ---- prediction metrics: one torch implementation; numpy inputs are converted ----------------


def _t(a: Any) -> torch.Tensor:
    return a if isinstance(a, torch.Tensor) else torch.as_tensor(np.asarray(a))


def ade_per_mode(mean: Any, target: Any, valid: Any) -> torch.Tensor:
    """Average L2 over valid steps for each mode: mean (..., M, T, 2), target (..., T, 2) -> (..., M)."""
    mean, target, valid = _t(mean), _t(target), _t(valid).to(_t(mean).dtype)
    d = (mean - target[..., None, :, :]).norm(dim=-1)
    return (d * valid[..., None, :]).sum(-1) / valid.sum(-1).clamp(min=1)[..., None]


def min_ade(mean: Any, target: Any, valid: Any) -> torch.Tensor:
    """Over agents with any valid future step: mean of (min over modes of the ADE)."""
    has = _t(valid).any(-1)
    best = ade_per_mode(mean, target, valid).min(-1).values
    return (best * has).sum() / has.sum().clamp(min=1)


def score_accuracy(mean: Any, logits: Any, target: Any, valid: Any) -> torch.Tensor:
    """Fraction of agents whose most probable mode is the mode closest to the ground truth."""
    has = _t(valid).any(-1)
    hit = ade_per_mode(mean, target, valid).argmin(-1) == _t(logits).argmax(-1)
    return (hit & has).sum() / has.sum().clamp(min=1)


def consistency(curr: Any, prev: Any) -> torch.Tensor:
    """The paper's consistency between consecutive frames, for agents predicted in both.

    curr, prev: (N, M, T_f, 2) predictions in one common (world) frame at steps t and t-1; returns
    mean over agents and modes of (1/(T_f-1)) sum_tau ||b_t(m, tau) - b_{t-1}(m, tau + 1)||^2.
    """
    c, p = _t(curr), _t(prev)
    return ((c[..., :-1, :] - p[..., 1:, :]) ** 2).sum(-1).mean()
