"""What node costs are computed from: predicted agents as covering circles, mode weights, weights.

The costs themselves (collision risk against predicted beliefs, comfort, route deviation, speed)
run compiled in `kernels.py`. Vehicles are covered by three circles along their length, each
circumscribing one third of the L x W rectangle, so circle overlap is implied by rectangle overlap
(it never misses one; the property test checks this against an exact separating-axis test). Each
cost is averaged over the node's steps, as the paper says.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from actors.planner.kernels import collision_risk_sum
from actors.planner.macro_actions import Segment
from common.config import PlannerConfig

F = NDArray[np.float64]
CIRCLES = 3
EGO_SIZE = (5.0, 2.0)
"""The ego's length and width (highway-env's vehicle)."""


def circle_geometry(length: F, width: F) -> tuple[F, F]:
    """Centre offsets along the heading (..., 3) and radius (...,) covering an L x W rectangle."""
    third = length / CIRCLES
    offsets = np.stack([-third, np.zeros_like(third), third], axis=-1)
    radius = np.hypot(third / 2.0, width / 2.0)
    return offsets, radius


def circle_centres(x: F, y: F, heading: F, offsets: F) -> F:
    """(...,) poses and (..., 3) offsets -> (..., 3, 2) circle centres."""
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    return np.stack([x[..., None] + c * offsets, y[..., None] + s * offsets], axis=-1)


@dataclass
class Obstacles:
    """Predicted agents x modes, per absolute future step, prepared once per decision.

    centres (T, Q, 3, 2) circle centres; weight (Q,) mode probability (0 if filtered by p_th);
    radius (Q,); Q = kept (agent, mode) pairs. Empty Q means nothing can collide.
    """

    centres: F
    radius: F
    weight: F
    centre_xy: F  # (T, Q, 2) vehicle centres, for the cheap distance pre-check
    extent: F  # (Q,) farthest circle edge from the vehicle centre

    @classmethod
    def empty(cls, horizon: int) -> Obstacles:
        z = np.zeros(0)
        return cls(np.zeros((horizon, 0, 3, 2)), z, z, np.zeros((horizon, 0, 2)), z)

    def arrays(self) -> tuple[F, F, F, F, F]:
        """The fields in the order the compiled kernels take them."""
        return (self.centre_xy, self.centres, self.radius, self.weight, self.extent)


def mode_weights(probs: F, cfg: PlannerConfig) -> F:
    """p * 1(p >= p_th), or only each agent's most likely mode (Table III's p_max row)."""
    if cfg.most_likely_only:
        keep = probs == probs.max(axis=-1, keepdims=True)
        first = np.cumsum(keep, axis=-1) == 1  # one mode per agent even under ties
        return np.where(keep & first, probs, 0.0)
    return np.where(probs >= cfg.p_threshold, probs, 0.0)


def prepare_obstacles(
    traj: F,
    probs: F,
    sizes: F,
    cfg: PlannerConfig,
    ego_xy: F,
    reach_m: float,
    current_heading: F,
    follows: NDArray[np.bool_] | None = None,
) -> Obstacles:
    """traj (A, M, T, 2) world positions, probs (A, M), sizes (A, 2) length/width; `follows` (A,):
    which agents follow the ego (`followers`; none if not given), whose modes are left out.

    Agent-modes that never come within `reach_m` of the ego's position, or whose weight is zero,
    are dropped here, so the per-node work only sees what can matter.
    """
    a, m, t, _ = traj.shape
    if a == 0:
        return Obstacles.empty(t)
    w = mode_weights(probs, cfg)
    near = (np.linalg.norm(traj - ego_xy, axis=-1) < reach_m).any(-1)
    keep = (w > 0) & near
    if follows is not None:
        keep &= ~follows[:, None]
    if not keep.any():
        return Obstacles.empty(t)
    ai, mi = np.nonzero(keep)
    pts = traj[ai, mi]  # (Q, T, 2)
    d = np.diff(pts, axis=1, prepend=pts[:, :1] - 1e-6)
    heading = np.arctan2(d[..., 1], d[..., 0])
    # where the agent barely moves the finite-difference heading is noise: keep its current heading
    still = np.linalg.norm(d, axis=-1) < 1e-3
    heading = np.where(still, current_heading[ai][:, None], heading)
    offsets, radius = circle_geometry(sizes[ai, 0], sizes[ai, 1])
    radius = radius + cfg.clearance_m
    centres = circle_centres(pts[..., 0], pts[..., 1], heading, offsets[:, None, :])  # (Q, T, 3, 2)
    extent = offsets.max(axis=-1) + radius
    # step-major and contiguous: the compiled risk loop reads one step's agent-modes together
    return Obstacles(
        np.ascontiguousarray(centres.transpose(1, 0, 2, 3)),
        radius,
        w[ai, mi],
        np.ascontiguousarray(pts.transpose(1, 0, 2)),
        extent,
    )


def collision_risk(
    seg: Segment, start_step: int, obs: Obstacles, ego_size: tuple[float, float], absorbing: bool = True
) -> F:
    """Paper Eq. (7): per rollout k, sum over agents i and modes j with p_j >= p_th of
    p_j * overlap(s^e(n), b^i(j, n)), averaged over the node's steps; with `absorbing`
    (`planner.collision_ends`), a contact counts from its first step on. Returns (K,)."""
    k = seg.states.shape[1]
    if obs.weight.size == 0:
        return np.zeros(k)
    ego_off, ego_r = ego_circles(ego_size)
    return collision_risk_sum(seg.states, start_step, *obs.arrays(), ego_off, ego_r, absorbing)


_EGO_CIRCLES: dict[tuple[float, float], tuple[F, float]] = {}


def ego_circles(size: tuple[float, float]) -> tuple[F, float]:
    """The ego's covering circles for an (L, W): centre offsets (3,) and radius, computed once."""
    if size not in _EGO_CIRCLES:
        off, r = circle_geometry(np.array(size[0]), np.array(size[1]))
        _EGO_CIRCLES[size] = (off, float(r))
    return _EGO_CIRCLES[size]


def cost_weights(cfg: PlannerConfig) -> F:
    """The weights of Eq. (6)'s node terms, in `kernels.node_rewards`' order: collision, off-road,
    then the five `kernels.node_cost_terms` terms."""
    return np.array(
        [
            cfg.w_collision,
            cfg.w_offroad,
            cfg.w_acceleration,
            cfg.w_jerk,
            cfg.w_lateral_acceleration,
            cfg.w_route,
            cfg.w_speed,
        ]
    )
