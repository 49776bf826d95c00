"""Losses: the paper's GMM loss on the positive mode, the belief's consistency term, and the
decoder's off-road term."""

from __future__ import annotations

import torch
from torch import Tensor

from learner.drivable import LANE_HALF_WIDTH_M, OFFROAD_EVERY, centreline_distance, lane_waypoints, on_map
from learner.geometry import to_global, to_local
from learner.metrics import consistency
from learner.models.gmm import GMMOutput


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


def change_frame(points: Tensor, src: Tensor, dst: Tensor) -> Tensor:
    """Points (n, ..., 2) given in frames src (n, 3: world x, y, heading), expressed in frames dst."""
    # the source frame's origin and heading seen from the destination frame
    origin = torch.cat([to_local(src[:, :2], dst), (src[:, 2:] - dst[:, 2:])], -1)
    return to_global(points, origin.view(-1, *(1,) * (points.dim() - 2), 3))


def consistency_loss(mean: Tensor, pose: Tensor, pairs: Tensor) -> Tensor:
    """The paper's prediction consistency (`learner.metrics.consistency`, squared metres) as a loss:
    for each pair of rows (current, previous) of one agent at consecutive steps, every mode's
    prediction against the previous step's one step further on, both in the current frame.
    mean (R, M, T_f, 2) in each row's agent frame; pose (R, 3) each row's frame; pairs (P, 2).

    The GMM loss scores only the mode nearest the ground truth; the others, and how a prediction
    moves between frames, are free under it. This term is what asks a belief to hold."""
    cur, prev = pairs[:, 0], pairs[:, 1]
    return consistency(mean[cur], change_frame(mean[prev], pose[prev], pose[cur]))


def mode_excess(
    mean: Tensor, target: Tensor, valid: Tensor, batch: dict[str, Tensor], first: int
) -> tuple[Tensor, Tensor]:
    """How far, beyond the lane's half-width, each mode's positions lie from the observed lane
    centrelines, at every `OFFROAD_EVERY`-th step: (B, A, M, K) metres, and (B, A, K) the steps
    judged (ground truth on the observed map). mean (B, A, M, T, 2) of agent tokens
    first..first+A-1; target (B, A, T, 2)."""
    steps = slice(OFFROAD_EVERY - 1, None, OFFROAD_EVERY)
    waypoints, wp_valid = lane_waypoints(batch, first, mean.shape[1])
    judged = on_map(target[..., steps, :], valid[..., steps], waypoints, wp_valid)
    pts = mean[..., steps, :]  # (B, A, M, K, 2)
    m, k = pts.shape[2], pts.shape[3]
    d = centreline_distance(pts.flatten(2, 3), waypoints, wp_valid).unflatten(2, (m, k))
    # unjudged steps may be infinitely far (no waypoint): zero them before relu, not after
    d = torch.where(judged[:, :, None, :], d, torch.zeros_like(d))
    return torch.relu(d - LANE_HALF_WIDTH_M), judged


def offroad_losses(
    pred: GMMOutput, target: Tensor, valid: Tensor, batch: dict[str, Tensor], first: int
) -> tuple[Tensor, Tensor]:
    """The decoder's two off-road terms from one nearest-waypoint search (`mode_excess`), for agent
    tokens first..first+A-1 (pred.mean (B, A, M, T, 2)):
    - on the positions: every mode's excess distance off the drivable area (metres), averaged over
      modes and judged steps; it moves the modes themselves toward the lanes;
    - on the scores: the expected excess under the mode probabilities with the distances held
      fixed, averaged over agents with a judged step; it moves no mode, it only scores an off-road
      one down, so the most likely mode is an on-road one without the GMM loss's positions paying."""
    excess, judged = mode_excess(pred.mean, target, valid, batch, first)
    w = judged.to(pred.mean.dtype)  # (B, A, K)
    per_step = w[:, :, None, :].expand_as(excess)
    position = (excess * per_step).sum() / per_step.sum().clamp(min=1.0)
    per_mode = (excess.detach() * per_step).sum(-1) / w.sum(-1, keepdim=True).clamp(min=1.0)  # (B, A, M)
    has = w.sum(-1) > 0
    score = ((pred.probs * per_mode).sum(-1) * has).sum() / has.sum().clamp(min=1)
    return position, score
