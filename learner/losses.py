"""Losses: the paper's GMM loss on the positive mode, and the decoder's off-road term."""

from __future__ import annotations

import torch
from torch import Tensor

from learner.drivable import LANE_HALF_WIDTH_M, centreline_distance, lane_waypoints, on_map
from learner.models.decoder import GMMOutput


def positive_mode(mean: Tensor, target: Tensor, valid: Tensor) -> Tensor:
    """Index of the mode with the smallest L2 distance to the ground truth over valid steps.

    mean (..., M, T, 2), target (..., T, 2), valid (..., T) -> (...,) long.
    """
    d = torch.linalg.norm(mean - target[..., None, :, :], dim=-1)  # (..., M, T)
    d = (d * valid[..., None, :]).sum(-1)
    return d.argmin(-1)


def gmm_loss(pred: GMMOutput, target: Tensor, valid: Tensor, best: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Paper Eq. (10): log sx + log sy + 0.5((dx/sx)^2 + (dy/sy)^2) - log p on the positive mode.

    Averaged over valid steps; the mode term once per agent with any valid step. The positive mode
    is the closest to the ground truth unless `best` (...,) names it. Returns (loss, positive modes).
    """
    valid = valid.to(target.dtype)
    if best is None:
        best = positive_mode(pred.mean.detach(), target, valid)
    idx = best[..., None, None, None].expand(*best.shape, 1, *pred.mean.shape[-2:])
    mu = pred.mean.gather(-3, idx).squeeze(-3)
    sigma = pred.sigma.gather(-3, idx).squeeze(-3)
    z = (target - mu) / sigma
    nll = torch.log(sigma).sum(-1) + 0.5 * (z**2).sum(-1)  # (..., T)
    has = valid.sum(-1) > 0
    reg = (nll * valid).sum() / valid.sum().clamp(min=1.0)
    log_p = torch.log_softmax(pred.logits, dim=-1).gather(-1, best[..., None]).squeeze(-1)
    cls = -(log_p * has).sum() / has.sum().clamp(min=1)
    return reg + cls, best


OFFROAD_EVERY = 10
"""Steps between the points the off-road term scores (a smooth path cannot leave the road between them)."""


def offroad_loss(mean: Tensor, target: Tensor, valid: Tensor, batch: dict[str, Tensor], first: int) -> Tensor:
    """How far, beyond the lane's half-width, every mode's positions lie from the observed lane
    centrelines (metres, averaged over modes and scored steps), at the steps whose ground truth is
    on the observed map. mean (B, A, M, T, 2) of agent tokens first..first+A-1; target (B, A, T, 2)."""
    steps = slice(OFFROAD_EVERY - 1, None, OFFROAD_EVERY)
    waypoints, wp_valid = lane_waypoints(batch, first, mean.shape[1])
    judged = on_map(target[..., steps, :], valid[..., steps], waypoints, wp_valid)  # (B, A, K)
    pts = mean[..., steps, :]  # (B, A, M, K, 2)
    m, k = pts.shape[2], pts.shape[3]
    d = centreline_distance(pts.flatten(2, 3), waypoints, wp_valid).unflatten(2, (m, k))
    w = judged[:, :, None, :].expand_as(d).to(mean.dtype)
    excess = torch.relu(torch.where(w > 0, d, torch.zeros_like(d)) - LANE_HALF_WIDTH_M)
    return (excess * w).sum() / w.sum().clamp(min=1.0)
