"""The anchors decoded modes are residuals on: where an agent goes if it keeps doing what it does.

Constant velocity drives straight ahead at the current speed; the lane anchor drives at the
current speed along the observed lane centrelines, which the straight line leaves on every curve
(docs/MEASUREMENTS.md has both off the drivable area on the offline validation samples). An agent
has R = 1 or 2 anchors (`model.anchor`, `ANCHORS`), each K points, one every `ANCHOR_STRIDE` steps
(`anchor_times`); the decoder interpolates them to every step, so the prediction buffers carry
R x K x 2 numbers per agent instead of T_f x 2 (the lane rollout itself steps at most `STEP_M`).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from common.config import Config
from learner.drivable import OFFROAD_M, lane_headings, lane_waypoints

ANCHOR_STRIDE = 5
"""Steps between anchor points: 0.5 s at highway-env's 10 Hz. On the offline validation samples
the lane anchor is as far off the drivable area at 0.5 s steps as at 0.1 s (1.1% and 1.0% of its
points); at 1 s steps it overshoots bends and loses the lane (5.1%)."""
ALIGNED_COS = math.cos(math.pi / 4)
"""A waypoint guides an agent only if the lane there points within 45 degrees of the agent's
heading, so it never follows an oncoming lane or the crossing lane of an intersection."""
SNAP_M = OFFROAD_M
"""...and only if it is this near: farther, the agent is off every observed lane (or past the
map's edge) and the anchor goes straight on."""


STEP_M = 2.0
"""The longest step of the lane rollout: an anchor step at speed covers up to 10 m in 0.5 s, and a
chord that long on a roundabout's ring lands out of reach of the ring, or on the other lane of a
fork, turning on centimetres of the agent's position."""


ANCHORS = {"constant_velocity": ("straight",), "lane": ("lane",), "mixed": ("lane", "straight")}
"""Each `model.anchor`'s anchors, in order: with R of them, mode m is a residual on anchor m * R // M
(`mixed`: the first half of the modes on the lane, the rest straight on)."""


def anchor_times(future_steps: int, dt: float) -> Tensor:
    """(K,) the anchor points' times: every `ANCHOR_STRIDE` steps, the last at the horizon."""
    k = math.ceil(future_steps / ANCHOR_STRIDE)
    steps = torch.clamp(ANCHOR_STRIDE * torch.arange(1, k + 1), max=future_steps)
    return dt * steps.to(torch.float32)


def anchor_shape(cfg: Config) -> tuple[int, int]:
    """(R, K): a config's anchors per agent and points per anchor, the trailing shape of the
    episode buffers' anchors before their (x, y)."""
    return len(ANCHORS[cfg.model.anchor]), len(anchor_times(cfg.observation.future_steps, cfg.scenario.dt))


def interpolation(future_steps: int, dt: float) -> Tensor:
    """(T_f, K) weights taking an anchor's K points (its start, the origin, implied) to every step."""
    knots = torch.cat([torch.zeros(1), anchor_times(future_steps, dt)]).double()
    t = dt * torch.arange(1, future_steps + 1, dtype=torch.float64)
    hi = torch.searchsorted(knots, t).clamp(1, len(knots) - 1)
    frac = (t - knots[hi - 1]) / (knots[hi] - knots[hi - 1])
    w = torch.zeros(future_steps, len(knots), dtype=torch.float64)
    rows = torch.arange(future_steps)
    w[rows, hi - 1] = 1 - frac
    w[rows, hi] += frac
    return w[:, 1:].float()


def constant_velocity_anchor(speed: Tensor, times: Tensor) -> Tensor:
    """speed (...,) along each agent's heading -> (..., K, 2) points straight ahead, in its frame."""
    x = speed[..., None] * times
    return torch.stack([x, torch.zeros_like(x)], -1)


@torch.no_grad()
def lane_anchor(batch: dict[str, Tensor], speed: Tensor, times: Tensor, prior: Tensor | None = None) -> Tensor:
    """(B, A) agent tokens 0..A-1 at their current speeds -> (B, A, K, 2) points in their frames,
    rolled out along the nearest aligned centreline: each anchor step moves along the lane
    direction at the nearest waypoint and back onto that lane's centre (highway-env's own lane
    keeping, at the anchor's resolution); an agent with no aligned waypoint near goes straight,
    and an absent agent token gets the straight anchor without a rollout.

    `prior` (B, A, K, 2), in the same frames, NaN where there is none: where each agent's previous
    lane anchor is at these points' times. Of the aligned waypoints within reach, a step then takes
    the one nearest to its own position and to the prior's together, so where two lanes part (a
    ring and an exit, a fork) the rollout stays on the branch it took the step before until the
    agent is out of that branch's reach; without it, which branch wins turns on centimetres of the
    agent's position, and whole modes jump from one step to the next.

    Every agent rolls out in token 0's frame, where the waypoints are placed once (not once per
    agent frame), and its points are moved into its own frame at the end. In numpy: an actor rolls
    out one observation's few agents, K steps of a few operations on (agents x waypoints) arrays,
    where torch's per-operation overhead cost more than the rest of the decoder."""
    out = constant_velocity_anchor(speed, times).numpy().copy()  # (B, A, K, 2)
    present = batch["agents_mask"][..., -1].bool()
    keep = batch["polylines_mask"].flatten(1).any(0).numpy()  # padding waypoints of every batch element cost nothing
    if not bool(present.any()) or not keep.any():
        return torch.from_numpy(out)
    b, a = (i.numpy() for i in present.nonzero(as_tuple=True))
    wp, valid = (x[:, 0, keep].numpy() for x in lane_waypoints(batch, 0, 1))  # (B, W, ...) in token 0's frame
    heading = lane_headings(batch, 0, 1)[:, 0, keep].numpy()
    wp_sq = np.where(valid, (wp * wp).sum(-1), np.inf)  # (B, W)
    lane_dir = np.stack([np.cos(heading), np.sin(heading)], -1)  # (B, W, 2)
    rows = np.arange(len(b))
    g = np.zeros_like(b)  # the agents' rows of the waypoint arrays
    if len(wp) > 1:  # with one batch element (an actor's observation) every agent shares them
        wp, wp_sq, lane_dir, g = wp[b], wp_sq[b], lane_dir[b], rows
    pose = batch["rel_pose"][b, 0, a].numpy()  # (P, 3): each agent's pose in token 0's frame
    pos = pose[:, :2].copy()
    start_dir = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], -1)
    direction = start_dir.copy()  # of travel
    v = speed[b, a].numpy()
    c, s = start_dir[:, None, 0], start_dir[:, None, 1]
    held = has = None
    if prior is not None:  # into token 0's frame; points without a prior weigh nothing
        local = prior[b, a].numpy()
        held = np.stack([c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1]], -1)
        held = held + pose[:, None, :2]
        has = np.isfinite(held).all(-1, keepdims=True)  # (P, K, 1)
        held = np.where(has, held, 0.0)
    points = np.empty((len(b), len(times), 2), np.float32)
    gaps = np.diff(times.numpy(), prepend=np.float32(0.0))
    # steps of at most STEP_M, so that no step leaves the lane's reach on a bend
    split = max(1, int(np.ceil(float(v.max(initial=0.0)) * float(gaps.max()) / STEP_M)))
    for i, dt in enumerate(np.repeat(gaps / split, split)):
        k = i // split
        # |p - w|^2 less |p|^2 (the same for every w); waypoints pointing elsewhere, or out of
        # reach, do not count
        dist = wp_sq - 2 * np.matmul(wp, pos[..., None])[..., 0]
        dist[np.matmul(lane_dir, direction[..., None])[..., 0] < ALIGNED_COS] = np.inf
        dist[dist + (pos * pos).sum(-1, keepdims=True) > SNAP_M**2] = np.inf
        cost = dist
        if held is not None and has is not None:
            near_prior = wp_sq - 2 * np.matmul(wp, held[:, k, :, None])[..., 0]
            cost = dist + np.where(has[:, k], near_prior, 0.0)
        idx = cost.argmin(-1)
        found = np.isfinite(dist[rows, idx])[:, None]
        near, along = wp[g, idx], lane_dir[g, idx]
        step = (v * dt)[:, None]
        # project onto the lane's line at the waypoint, then step along it
        ahead = ((pos - near) * along).sum(-1, keepdims=True) + step
        pos = np.where(found, near + ahead * along, pos + step * direction)
        direction = np.where(found, along, direction)
        points[:, k] = pos
    rel = points - pose[:, None, :2]  # into each agent's own frame
    out[b, a, :, 0] = c * rel[..., 0] + s * rel[..., 1]
    out[b, a, :, 1] = c * rel[..., 1] - s * rel[..., 0]
    return torch.from_numpy(out)


def agent_anchors(
    batch: dict[str, Tensor], speed: Tensor, times: Tensor, kind: str, prior: Tensor | None = None
) -> Tensor:
    """(B, A) agent tokens at their current speeds -> (B, A, R, K, 2), their R = len(ANCHORS[kind]);
    `prior`: the lane anchor's (`lane_anchor`)."""
    made = {
        "straight": lambda: constant_velocity_anchor(speed, times),
        "lane": lambda: lane_anchor(batch, speed, times, prior),
    }
    return torch.stack([made[name]() for name in ANCHORS[kind]], -3)
