"""How far predicted positions lie from the observed lane centrelines: the decoder's off-road loss
term and the off-road metric read the same geometry.

The drivable area is what the observation shows: the N_m lane-centreline polylines near the ego,
each in the frame of its first waypoint, whose pose in every agent's frame is in `rel_pose`. A
position is off the drivable area when it is farther than `OFFROAD_M` from every observed
waypoint: highway-env's lanes are 4 m wide, so 2 m from the centreline is the lane's edge, and
waypoints 1 m apart put a point on the edge at most 0.5 m farther from its nearest waypoint than
from the centreline. Positions beyond the map's coverage cannot be judged; callers count only the
steps whose ground truth is on the map.
"""

from __future__ import annotations

from typing import Any

import torch
from numpy.typing import NDArray
from torch import Tensor

from common.layout import MAP_FEATURES
from learner.geometry import to_global
from learner.lookup import nearest_index

MAP_COS_H, MAP_SIN_H = MAP_FEATURES.index("cos_h"), MAP_FEATURES.index("sin_h")

LANE_HALF_WIDTH_M = 2.0
OFFROAD_M = LANE_HALF_WIDTH_M + 0.5
OFFROAD_EVERY = 10
"""Steps between the points the off-road terms and the map prior score (a smooth path cannot
leave the road between them)."""


def waypoints_of(batch: dict[str, Tensor], tokens: Tensor) -> tuple[Tensor, Tensor]:
    """Every observed waypoint in the frame of each agent token of `tokens` (A,): (B, A, N_m,
    N_w, 2) positions and (B, A, N_m, N_w) validity."""
    pose = polyline_poses(batch, tokens)
    local = batch["polylines"][..., :2]  # (B, N_m, N_w, 2) in each polyline's own frame
    points = to_global(local[:, None], pose[..., None, :])
    return points, batch["polylines_mask"][:, None].expand(-1, len(tokens), -1, -1)


def polyline_poses(batch: dict[str, Tensor], tokens: Tensor) -> Tensor:
    """(B, A, N_m, 3) each polyline's origin (its own frame) in the frame of each agent token of
    `tokens` (A,)."""
    return batch["rel_pose"][:, tokens, batch["agents"].shape[1] :]


def headings_of(batch: dict[str, Tensor], tokens: Tensor) -> Tensor:
    """The lane direction at every observed waypoint in the frame of each agent token of
    `tokens` (A,): (B, A, N_m, N_w) radians."""
    pose = polyline_poses(batch, tokens)
    local = batch["polylines"]
    heading = torch.atan2(local[..., MAP_SIN_H], local[..., MAP_COS_H])  # (B, N_m, N_w)
    return pose[..., 2:3] + heading[:, None]


def lane_waypoints(batch: dict[str, Tensor], first: int, count: int) -> tuple[Tensor, Tensor]:
    """`waypoints_of` agent tokens first..first+count-1, flat: (B, A, N_m * N_w, 2) positions and
    (B, A, N_m * N_w) validity."""
    points, valid = waypoints_of(batch, torch.arange(first, first + count))
    return points.flatten(2, 3), valid.flatten(2, 3)


def lane_headings(batch: dict[str, Tensor], first: int, count: int) -> Tensor:
    """`headings_of` agent tokens first..first+count-1, flat (`lane_waypoints`' order)."""
    return headings_of(batch, torch.arange(first, first + count)).flatten(2, 3)


def centreline_distance(points: Tensor, waypoints: Tensor, valid: Tensor) -> Tensor:
    """Distance of each of `points` (B, A, K, 2) to its nearest valid waypoint (B, A, W, 2) -> (B, A, K);
    infinite where an agent sees no waypoint. Differentiable in `points`: the nearest waypoint is
    found without a graph, then the distance to it is taken with one."""
    pts, wps, ok = points.flatten(0, 1), waypoints.flatten(0, 1), valid.flatten(0, 1)  # one row per agent
    idx = torch.from_numpy(nearest_index(*(as_numpy(t) for t in (pts, wps, ok))))  # (B*A, K), no graph
    nearest = wps.gather(1, idx[..., None].expand(-1, -1, 2))
    dist = (pts - nearest).norm(dim=-1)
    return torch.where(ok.any(-1, keepdim=True), dist, torch.inf).view(points.shape[:-1])


def as_numpy(t: Tensor) -> NDArray[Any]:
    """A tensor's values as a contiguous array for a compiled lookup (no graph, float32 or bool)."""
    t = t.detach()
    return (t if t.dtype == torch.bool else t.float()).contiguous().numpy()


def on_map(target: Tensor, valid: Tensor, waypoints: Tensor, wp_valid: Tensor) -> Tensor:
    """(B, A, T) the valid ground-truth steps that lie on the observed map (where the drivable area
    is known)."""
    with torch.no_grad():
        return valid.bool() & (centreline_distance(target, waypoints, wp_valid) <= OFFROAD_M)


def offroad_share(mean: Tensor, waypoints: Tensor, valid: Tensor) -> Tensor:
    """(B, A, M) the share of each mode's every `OFFROAD_EVERY`-th position (mean (B, A, M, T, 2))
    farther than `OFFROAD_M` from every observed waypoint (`lane_waypoints` of the same agents).
    Nothing here knows the future, so a point past the map's edge counts as off: an agent that
    sees no waypoint has every mode at 1, which ranks its modes as before."""
    pts = mean[..., OFFROAD_EVERY - 1 :: OFFROAD_EVERY, :]
    b, a, m, k, _ = pts.shape
    with torch.no_grad():
        off = centreline_distance(pts.reshape(b, a, m * k, 2), waypoints, valid) > OFFROAD_M
    return off.view(b, a, m, k).to(mean.dtype).mean(-1)


def map_prior(logits: Tensor, mean: Tensor, waypoints: Tensor, valid: Tensor, weight: float) -> Tensor:
    """Mode scores (B, A, M) times a map likelihood exp(-weight * `offroad_share`): p(mode | scene,
    map) from the decoder's p(mode | scene) and the prior that vehicles stay on the lanes. Applied
    where predictions are used, never in training: trained with it, the score would learn to undo
    it wherever the closest mode is off the map."""
    return logits - weight * offroad_share(mean, waypoints, valid)
