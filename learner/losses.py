"""Losses: the paper's GMM loss on the positive mode."""

from __future__ import annotations

import torch
from torch import Tensor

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
