"""What the planner assumes of the world beside its predictions: rules that hold for every road.

The predictions say what each agent will do; these rules say what any vehicle may or must do,
whatever a predictor says (DESIGN.md, "Planner"):
- a vehicle that follows the ego in its lane keeps its distance (`followers`): its modes are left
  out of the collision risk, so the ego never flees a prediction that drives it into the ego;
- a lane that ends forces its vehicles into the lanes that go on (`merged_at_lane_ends`);
- a vehicle beside the ego may change lanes into it (`with_cut_ins`): `replay` vehicles change
  lanes without checking for the ego;
- a vehicle that crosses the route may come a little sooner or later than its modes say
  (`with_time_gaps`): a gap in crossing traffic must hold against that error.
Each is a `planner.*` key; `assumed` applies them for one decision, on the agents projected
onto the route once (`OnRoute`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from actors.env import Scene
from actors.geometry import ReferencePath, wrap_angle
from actors.planner.costs import EGO_SIZE
from actors.predictors import Prediction
from common.config import PlannerConfig

F = NDArray[np.float64]
ALONG_RAD = np.pi / 4
"""An agent heads along the route when its heading is within this of the route's."""
LANE_WIDTH = 4.0
"""highway-env's lane width: how far beside the ego a vehicle is in the next lane."""
CUT_IN_S = 3.0
"""How long a lane change into the ego's lane takes (highway-env's lateral controller: about 3 s)."""
LANE_CHANGE_SIN = np.sin(np.pi / 4)
"""The sine of the largest heading off the lane a lane change takes (highway-env: 45 degrees)."""


@dataclass(frozen=True)
class OnRoute:
    """Agents in the Frenet frame of the ego's route, projected once per decision for every rule."""

    s: F
    l: F
    along: NDArray[np.bool_]
    """Heading along the route (within `ALONG_RAD`)."""

    @classmethod
    def of(cls, path: ReferencePath, pose: F) -> OnRoute:
        """Agents at poses (A, 3)."""
        if len(pose) == 0:
            return cls(np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool))
        s, l = path.project(pose[:, :2])
        return cls(s, l, np.abs(wrap_angle(pose[:, 2] - path.heading(s))) < ALONG_RAD)


def assumed(scene: Scene, pred: Prediction, cfg: PlannerConfig) -> tuple[F, F, NDArray[np.bool_] | None]:
    """The predictions (A, M', T, 2), their probabilities (A, M') and which agents follow the ego,
    with the rules `cfg` enables applied, over the planner's horizon."""
    traj, probs = pred.traj[:, :, : cfg.horizon], pred.probs
    agents = OnRoute.of(scene.path, pred.pose)
    if cfg.lane_ends_merge:
        traj = merged_at_lane_ends(scene.path, traj, agents, pred.sizes[:, 1])
    if cfg.cut_in_probability > 0:
        speed_of = dict(zip(scene.agents.ids.tolist(), scene.agents.speed.tolist(), strict=True))
        speed = np.array([speed_of[int(i)] for i in pred.ids], dtype=np.float64)
        traj, probs = with_cut_ins(
            scene.path, scene.s, scene.l, traj, probs, agents, speed, pred.sizes, cfg.cut_in_probability, scene.dt
        )
    if cfg.time_gap_s > 0:
        traj, probs = with_time_gaps(traj, probs, round(cfg.time_gap_s / scene.dt), ~agents.along)
    follows = followers(scene.s, scene.l, agents, pred.sizes[:, 1]) if cfg.followers_keep_distance else None
    return traj, probs, follows


def with_time_gaps(traj: F, probs: F, steps: int, crossing: NDArray[np.bool_]) -> tuple[F, F]:
    """Predictions (A, M, T, 2), (A, M) with every mode of the `crossing` agents (A,) also `steps`
    sooner and `steps` later along its own path, at its probability (the others' copies at
    probability 0): a gap accepted on a mode's mean arrival must also hold if the agent comes that
    much sooner or later (the error a mode makes along its path)."""
    if steps <= 0 or traj.shape[2] <= steps:
        return traj, probs
    sooner = np.concatenate([traj[:, :, steps:], np.repeat(traj[:, :, -1:], steps, axis=2)], axis=2)
    later = np.concatenate([np.repeat(traj[:, :, :1], steps, axis=2), traj[:, :, :-steps]], axis=2)
    shifted = probs * crossing[:, None]
    return np.concatenate([traj, sooner, later], axis=1), np.concatenate([probs, shifted, shifted], axis=1)


def followers(s: float, l: float, agents: OnRoute, width: F) -> NDArray[np.bool_]:
    """Which agents (widths (A,)) follow the ego at Frenet (s, l) of its route: behind it,
    overlapping its lateral extent, heading along the route. In both traffic modes such a vehicle
    has the ego as its leader and keeps its distance (IDM), so the planner does not flee a
    prediction that drives it into the ego (responsibility-sensitive safety says the same)."""
    beside = np.abs(agents.l - l) < 0.5 * (width + EGO_SIZE[1])
    return (agents.s < s) & agents.along & beside


def merged_at_lane_ends(path: ReferencePath, traj: F, agents: OnRoute, width: F) -> F:
    """Predictions (A, M, T, 2) with every agent that drives along the ego's route (widths (A,))
    kept on the road where it narrows: a lane that ends forces its vehicles into the lanes that go
    on, so a predicted point beyond a lateral bound that is narrower than the bound beside the
    agent now is moved onto it. Where the road keeps its width (an exit, a turn) a prediction that
    leaves the route's bounds is left as it is."""
    s0, l0 = agents.s, agents.l
    row0 = np.searchsorted(path.interior, s0, side="right")
    inside = agents.along & (l0 >= path.l_min[row0]) & (l0 <= path.l_max[row0])
    if not inside.any():
        return traj
    out = traj.copy()
    a = np.flatnonzero(inside)
    pts = traj[a]  # (n, M, T, 2)
    step = np.linalg.norm(np.diff(pts, axis=2, prepend=pts[:, :, :1]), axis=-1)
    s = s0[a, None, None] + np.cumsum(step, axis=2)  # arc length travelled, along the route
    row = np.searchsorted(path.interior, s, side="right")
    d = path.seg_dir[row]
    rel = pts - path.points[row]
    lat = d[..., 0] * rel[..., 1] - d[..., 1] * rel[..., 0]
    half = 0.5 * width[a, None, None]
    hi = np.where(path.l_max[row] < path.l_max[row0[a], None, None], path.l_max[row] - half, np.inf)
    lo = np.where(path.l_min[row] > path.l_min[row0[a], None, None], path.l_min[row] + half, -np.inf)
    shift = np.clip(lat, lo, hi) - lat
    normal = np.stack([-d[..., 1], d[..., 0]], axis=-1)
    out[a] = pts + normal * shift[..., None]
    return out


def with_cut_ins(
    path: ReferencePath,
    s: float,
    l: float,
    traj: F,
    probs: F,
    agents: OnRoute,
    speed: F,
    size: F,
    p_cut: float,
    dt: float,
) -> tuple[F, F]:
    """Predictions (A, M, T, 2), (A, M) with one more mode for each agent beside the ego (speeds
    (A,), sizes (A, 2)): in an adjacent lane, heading along the route, not behind the ego. The
    mode keeps its speed along the route and moves into the ego's lateral offset over `CUT_IN_S`,
    no faster sideways than its speed allows (a stopped vehicle does not cut in), at probability
    `p_cut`; where it does not apply it is a copy at probability 0. A vehicle beside the ego may
    change lanes into it (replay traffic does not check for the ego)."""
    a_n, _, t, _ = traj.shape
    extra = traj[:, :1].copy()
    weight = np.zeros((a_n, 1))
    if a_n and p_cut > 0:
        s_a, l_a = agents.s, agents.l
        gap = np.abs(l_a - l) - 0.5 * (size[:, 1] + EGO_SIZE[1])
        beside = agents.along & (gap > 0) & (gap < LANE_WIDTH) & (s_a > s - 0.5 * (size[:, 0] + EGO_SIZE[0]))
        time = dt * np.arange(1, t + 1)
        for a in np.flatnonzero(beside):
            offset = l - l_a[a]
            # a lane change needs forward motion: its lateral speed is at most v sin(45 degrees)
            rate = min(abs(offset) / CUT_IN_S, LANE_CHANGE_SIN * speed[a])
            moved = np.sign(offset) * np.minimum(rate * time, abs(offset))
            extra[a, 0] = path.position(s_a[a] + speed[a] * time, l_a[a] + moved)
            weight[a, 0] = p_cut
    return np.concatenate([traj, extra], axis=1), np.concatenate([probs, weight], axis=1)
