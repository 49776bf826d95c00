"""Task metrics over episodes: the one implementation used by evaluation, tests and benchmarks."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import torch
from torch.nn import functional as F

TASK_KEYS = ("success_rate", "task_time", "log_divergence", "episode_reward")
PREDICTION_KEYS = ("minADE", "consistency", "score_accuracy")


class EpisodeLike(Protocol):
    success: bool
    steps: int
    reward: float
    log_divergence: float
    decision_ms: list[float]
    prior_entropy: list[float]


def task_metrics(episodes: Sequence[EpisodeLike]) -> dict[str, Any]:
    """success_rate, task_time (mean steps), log_divergence (m), episode_reward, decision latency,
    and the mean root prior entropy (nats) over searched decisions (None for policies without)."""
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
        "prior_entropy": _mean_of_all([e.prior_entropy for e in episodes]),
    }


def _mean_of_all(per_episode: Sequence[Sequence[float]]) -> float | None:
    """Mean over every decision of every episode; None if there is none."""
    flat = [x for xs in per_episode for x in xs]
    return float(np.mean(flat)) if flat else None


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
    total, count = min_ade_total(mean, target, valid)
    return total / count.clamp(min=1)


def min_ade_total(mean: Any, target: Any, valid: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """`min_ade` as (sum, number of agents), so a data set pools it over its agents: a mean of
    per-batch means weights an agent of a sparse batch above one of a crowded batch."""
    has = _t(valid).any(-1)
    best = ade_per_mode(mean, target, valid).min(-1).values
    return (best * has).sum(), has.sum()


def score_accuracy(mean: Any, logits: Any, target: Any, valid: Any) -> torch.Tensor:
    """Fraction of agents whose most probable mode is the mode closest to the ground truth."""
    hits, count = score_accuracy_total(mean, logits, target, valid)
    return hits / count.clamp(min=1)


def score_accuracy_total(mean: Any, logits: Any, target: Any, valid: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """`score_accuracy` as (hits, number of agents), pooled like `min_ade_total`."""
    has = _t(valid).any(-1)
    hit = ade_per_mode(mean, target, valid).argmin(-1) == _t(logits).argmax(-1)
    return (hit & has).sum(), has.sum()


def consistency(curr: Any, prev: Any) -> torch.Tensor:
    """The paper's prediction consistency (Sec. IV-B, "Metrics"; unnumbered) between consecutive
    frames, for agents predicted in both.

    curr, prev: (N, M, T_f, 2) predictions in one common (world) frame at steps t and t-1; returns
    mean over agents and modes of (1/(T_f-1)) sum_tau ||b_t(m, tau) - b_{t-1}(m, tau + 1)||^2.
    """
    c, p = _t(curr), _t(prev)
    # the mean over (x, y) of the squared differences, doubled: their sum, in one fused pass (the
    # hindsight loss backpropagates through it over every mode of every step of its episodes)
    return 2.0 * F.mse_loss(c[..., :-1, :], p[..., 1:, :])


class StepPrediction(Protocol):
    ids: np.ndarray
    local: np.ndarray
    world: np.ndarray
    logits: np.ndarray


def prediction_metrics(episodes: Sequence[tuple[Sequence[StepPrediction], dict[str, np.ndarray]]]) -> dict[str, float]:
    """Pooled minADE, consistency and score accuracy over episodes of (per-step predictions, hindsight).

    minADE and score accuracy pool every (step, tracked agent) with a known future; consistency is
    averaged over steps whose agents were also predicted at the previous step (the paper's formula,
    agents matched by id, modes by index).
    """
    ade_sum, acc_sum, n_pairs = 0.0, 0.0, 0
    cons: list[float] = []
    for steps, truth in episodes:
        prev: StepPrediction | None = None
        for t, rec in enumerate(steps):
            n = len(rec.ids)
            if n:
                fut = truth["futures"][t, :n]
                valid = truth["valid"][t, :n]
                if not np.array_equal(truth["ids"][t, :n], rec.ids):
                    raise ValueError(f"step {t}: predicted ids {rec.ids} differ from the hindsight ids")
                m = rec.local.shape[-2]
                k = valid.any(-1)
                if k.any():
                    tf = min(m, fut.shape[-2])
                    mean, tgt, val = rec.local[k][..., :tf, :], fut[k][:, :tf], valid[k][:, :tf]
                    cnt = int(k.sum())
                    ade_sum += float(min_ade(mean, tgt, val)) * cnt
                    acc_sum += float(score_accuracy(mean, rec.logits[k], tgt, val)) * cnt
                    n_pairs += cnt
            if prev is not None and n:
                common, i, j = np.intersect1d(rec.ids, prev.ids, return_indices=True)
                if len(common):
                    cons.append(float(consistency(rec.world[i], prev.world[j])))
            prev = rec
    return {
        "minADE": ade_sum / n_pairs if n_pairs else float("nan"),
        "score_accuracy": acc_sum / n_pairs if n_pairs else float("nan"),
        "consistency": float(np.mean(cons)) if cons else float("nan"),
    }


def most_likely(mean: Any, logits: Any) -> torch.Tensor:
    """The most probable mode's trajectory: mean (..., M, T, 2), logits (..., M) -> (..., T, 2)."""
    mean, logits = _t(mean), _t(logits)
    idx = logits.argmax(-1)[..., None, None, None].expand(*logits.shape[:-1], 1, *mean.shape[-2:])
    return mean.gather(-3, idx).squeeze(-3)


def second_difference_total(traj: Any, valid: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """|p[t+1] - 2 p[t] + p[t-1]| (metres) of trajectories (..., T, 2) that start from the agent's
    current position (its frame's origin), summed over triples of valid steps, and their number
    (the mean is how much a path bends or jerks from one step to the next: a zig-zag of a metre per
    step shows as ~2 m)."""
    traj, valid = _t(traj), _t(valid).bool()
    full = torch.cat([torch.zeros_like(traj[..., :1, :]), traj], -2)
    ok = torch.cat([torch.ones_like(valid[..., :1]), valid], -1)
    d2 = (full[..., 2:, :] - 2 * full[..., 1:-1, :] + full[..., :-2, :]).norm(dim=-1)
    m = (ok[..., 2:] & ok[..., 1:-1] & ok[..., :-2]).to(d2.dtype)
    return (d2 * m).sum(), m.sum()
