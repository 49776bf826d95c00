"""Query-centric observations (DESIGN.md) and hindsight ground-truth futures, in numpy.

Agents: N_a x T_h x D_a, each agent's history in the frame of its *current* pose, ego first, then
the nearest others within the radius. Map: N_m x N_w x D_m lane-centreline polylines, each in the
frame of its first waypoint. `rel_pose` holds the pose of every token j in the frame of token i
(agents first, then polylines), which the encoder turns into its relative positional encoding.
Tracked agents (beliefs): the N nearest valid non-ego agents, i.e. agent tokens 1..N.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from actors.geometry import relative_poses, rotate, to_local, wrap_angle
from actors.simulator import AgentStates
from common.config import ObservationConfig
from common.layout import AGENT_FEATURES, MAP_FEATURES

__all__ = ["AGENT_FEATURES", "MAP_FEATURES", "LaneMap", "ObservationBuilder", "TrajectoryLog"]
SPEED_SCALE = 30.0  # m/s; speed limits are divided by it so features stay O(1)

F = NDArray[np.float64]


def lane_points(lane: Any, s: F) -> F:
    """Centreline points of a highway-env lane at arc lengths s (straight lanes in one numpy op)."""
    if type(lane).__name__ == "StraightLane":
        return np.asarray(lane.start) + s[:, None] * np.asarray(lane.direction)
    return np.array([lane.position(float(x), 0.0) for x in s])


class LaneMap:
    """All lane centrelines of a road cut into polylines of N_w waypoints, precomputed per scene."""

    def __init__(self, lanes: list[tuple[Any, bool]], cfg: ObservationConfig) -> None:
        n, step = cfg.waypoints, cfg.waypoint_spacing_m
        xy, mask, route, limit = [], [], [], []
        for lane, on_route in lanes:
            length = float(min(lane.length, 20_000.0))
            s = np.r_[np.arange(0.0, length, step), length]
            pts = lane_points(lane, s)
            # consecutive polylines share their end point so the centreline stays connected
            for start in range(0, max(len(pts) - 1, 1), n - 1):
                chunk = pts[start : start + n]
                pad = np.zeros((n, 2))
                pad[: len(chunk)] = chunk
                m = np.zeros(n, dtype=bool)
                m[: len(chunk)] = True
                if m.sum() < 2:
                    continue
                xy.append(pad)
                mask.append(m)
                route.append(on_route)
                limit.append(float(lane.speed_limit or SPEED_SCALE))
        self.xy = np.array(xy)  # (P, N_w, 2)
        self.mask = np.array(mask)  # (P, N_w)
        self.on_route = np.array(route, dtype=np.float64)
        self.speed_limit = np.array(limit) / SPEED_SCALE
        d = np.diff(self.xy, axis=1)
        d = np.concatenate([d, d[:, -1:]], axis=1)
        # the direction at the last valid waypoint repeats the previous segment's
        last = self.mask.sum(axis=1) - 1
        rows = np.arange(len(d))
        d[rows, last] = d[rows, last - 1]
        self.heading = np.arctan2(d[..., 1], d[..., 0])  # (P, N_w)
        self.pose = np.concatenate([self.xy[:, 0], self.heading[:, :1]], axis=1)  # (P, 3)


class ObservationBuilder:
    """Keeps per-agent histories for one episode and builds the observation dict each step."""

    def __init__(self, cfg: ObservationConfig) -> None:
        self.cfg = cfg
        self.lane_map: LaneMap | None = None
        self._rows: dict[int, int] = {}
        cap = 256
        self._pose = np.zeros((cap, cfg.history_steps, 3))
        self._vel = np.zeros((cap, cfg.history_steps, 2))
        self._size = np.zeros((cap, 2))
        self._valid = np.zeros((cap, cfg.history_steps), dtype=bool)
        self._t = -1
        self.current: AgentStates | None = None
        self.picked = np.zeros(0, dtype=np.intp)
        self.near = np.zeros(0, dtype=np.intp)

    @property
    def num_tokens(self) -> int:
        return self.cfg.num_agents + self.cfg.num_polylines

    def reset(self, lane_map: LaneMap) -> None:
        self.lane_map = lane_map
        self._rows.clear()
        self._valid[:] = False
        self._t = -1

    def _row(self, agent_id: int) -> int:
        row = self._rows.get(agent_id)
        if row is None:
            row = len(self._rows)
            if row >= len(self._size):
                grow = len(self._size)
                self._pose = np.concatenate([self._pose, np.zeros_like(self._pose[:grow])])
                self._vel = np.concatenate([self._vel, np.zeros_like(self._vel[:grow])])
                self._size = np.concatenate([self._size, np.zeros_like(self._size[:grow])])
                self._valid = np.concatenate([self._valid, np.zeros_like(self._valid[:grow])])
            self._rows[agent_id] = row
        return row

    def record(self, states: AgentStates) -> None:
        """Append one simulator step to the histories."""
        self._t += 1
        slot = self._t % self.cfg.history_steps
        self._valid[:, slot] = False
        rows = np.array([self._row(int(i)) for i in states.ids])
        self._pose[rows, slot] = states.pose
        self._vel[rows, slot] = states.velocity
        self._size[rows] = states.size
        self._valid[rows, slot] = True
        self.current = states

    def build(self) -> dict[str, NDArray[Any]]:
        cfg, states, lanes = self.cfg, self.current, self.lane_map
        if states is None or lanes is None:
            raise RuntimeError("record() a step before build()")
        na, th, nm = cfg.num_agents, cfg.history_steps, cfg.num_polylines
        ego_xy = states.pose[0, :2]

        # agents: ego first, then the nearest others within the radius
        dist = np.linalg.norm(states.pose[:, :2] - ego_xy, axis=1)
        order = np.argsort(dist[1:], kind="stable") + 1
        order = order[dist[order] <= cfg.radius_m][: na - 1]
        picked = np.r_[0, order]
        self.picked = picked  # rows of `current` in agent-token order
        rows = np.array([self._rows[int(i)] for i in states.ids[picked]])
        slots = (self._t - np.arange(th - 1, -1, -1)) % th  # oldest .. current
        hist_pose = self._pose[rows][:, slots]  # (k, T_h, 3)
        hist_vel = self._vel[rows][:, slots]
        hist_valid = self._valid[rows][:, slots] & (np.arange(th) >= th - 1 - self._t)
        origin = states.pose[picked]  # current poses (k, 3)
        xy = to_local(hist_pose[..., :2], origin[:, None, :])
        dh = wrap_angle(hist_pose[..., 2] - origin[:, None, 2])
        vel = rotate(hist_vel, -origin[:, None, 2])
        vx, vy = vel[..., 0], vel[..., 1]
        size = np.broadcast_to(self._size[rows][:, None, :], (len(rows), th, 2))
        feats = np.concatenate(
            [xy, np.cos(dh)[..., None], np.sin(dh)[..., None], vx[..., None], vy[..., None], size], axis=-1
        )
        # np.where, not multiplication: stale negative values times 0 would leave -0.0 behind
        feats = np.where(hist_valid[..., None], feats, 0.0)
        agents = np.zeros((na, th, len(AGENT_FEATURES)), dtype=np.float32)
        agents_mask = np.zeros((na, th), dtype=np.int8)
        agents[: len(picked)] = feats
        agents_mask[: len(picked)] = hist_valid
        ids = np.full(na, -1, dtype=np.int64)
        ids[: len(picked)] = states.ids[picked]

        # polylines: the nearest valid ones within the radius
        # squared, and the root of each polyline's least only: numpy's norm over a last axis of 2
        # is this sum, so the distances are bit-equal at a fraction of the cost on a long road
        delta = lanes.xy - ego_xy
        wp_dist2 = delta[..., 0] * delta[..., 0] + delta[..., 1] * delta[..., 1]
        wp_dist2[~lanes.mask] = np.inf
        pl_dist = np.sqrt(wp_dist2.min(axis=1))
        k = min(nm, len(pl_dist))
        near = np.argpartition(pl_dist, k - 1)[:k] if k < len(pl_dist) else np.arange(len(pl_dist))
        near = near[np.argsort(pl_dist[near], kind="stable")]
        near = near[pl_dist[near] <= cfg.radius_m]
        self.near = near  # the lane map's polylines in polyline-token order
        porigin = lanes.pose[near]
        pxy = to_local(lanes.xy[near], porigin[:, None, :])
        ph = wrap_angle(lanes.heading[near] - porigin[:, None, 2])
        pmask = lanes.mask[near]
        nw = cfg.waypoints
        pfeats = np.concatenate(
            [
                pxy,
                np.cos(ph)[..., None],
                np.sin(ph)[..., None],
                np.broadcast_to(lanes.on_route[near][:, None, None], (len(near), nw, 1)),
                np.broadcast_to(lanes.speed_limit[near][:, None, None], (len(near), nw, 1)),
            ],
            axis=-1,
        )
        pfeats = np.where(pmask[..., None], pfeats, 0.0)
        polylines = np.zeros((nm, nw, len(MAP_FEATURES)), dtype=np.float32)
        polylines_mask = np.zeros((nm, nw), dtype=np.int8)
        polylines[: len(near)] = pfeats
        polylines_mask[: len(near)] = pmask

        # pairwise relative poses of all valid tokens
        poses = np.zeros((self.num_tokens, 3))
        valid = np.zeros(self.num_tokens, dtype=bool)
        poses[: len(picked)] = origin
        valid[: len(picked)] = True
        poses[na : na + len(near)] = porigin
        valid[na : na + len(near)] = True
        rel = np.where((valid[:, None] & valid[None, :])[..., None], relative_poses(poses), 0.0)

        tracked = np.full(cfg.num_tracked, -1, dtype=np.int64)
        n_tr = min(cfg.num_tracked, len(picked) - 1)
        tracked[:n_tr] = np.arange(1, n_tr + 1)
        return {
            "agents": agents,
            "agents_mask": agents_mask,
            "polylines": polylines,
            "polylines_mask": polylines_mask,
            "rel_pose": rel.astype(np.float32),
            "agent_ids": ids,
            "tracked": tracked,
        }


class TrajectoryLog:
    """Every vehicle's pose at every step of an episode, for ground-truth futures in hindsight."""

    def __init__(self) -> None:
        self._steps: list[AgentStates] = []
        self._dense: tuple[dict[int, int], F, NDArray[np.bool_]] | None = None

    def reset(self) -> None:
        self._steps.clear()
        self._dense = None

    def record(self, states: AgentStates) -> None:
        self._steps.append(states)
        self._dense = None

    def __len__(self) -> int:
        return len(self._steps)

    def _table(self) -> tuple[dict[int, int], F, NDArray[np.bool_]]:
        if self._dense is None:
            rows: dict[int, int] = {}
            for st in self._steps:
                for i in st.ids:
                    rows.setdefault(int(i), len(rows))
            pose = np.zeros((len(rows) + 1, len(self._steps), 3))  # last row: padding ids
            valid = np.zeros((len(rows) + 1, len(self._steps)), dtype=bool)
            for t, st in enumerate(self._steps):
                r = np.array([rows[int(i)] for i in st.ids])
                pose[r, t] = st.pose
                valid[r, t] = True
            self._dense = (rows, pose, valid)
        return self._dense

    def recent(self, agent_id: int, steps: int) -> tuple[F, F]:
        """An agent's poses (n, 3) and speeds (n,) over the last `steps` steps, where present."""
        picked = [(st.pose[k], st.speed[k]) for st in self._steps[-steps:] for k in np.flatnonzero(st.ids == agent_id)]
        if not picked:
            return np.zeros((0, 3)), np.zeros(0)
        return np.array([p for p, _ in picked]), np.array([v for _, v in picked])

    def futures(self, t: int, ids: NDArray[np.int64], horizon: int) -> tuple[F, NDArray[np.bool_]]:
        """Positions of agents `ids` at steps t+1..t+horizon in each agent's frame at step t.

        Returns (len(ids), horizon, 2) and a validity mask: False where the agent does not exist at
        that step (left the scene, or the episode ended first) or the id is padding (-1).
        """
        rows_of, pose, valid = self._table()
        pad = len(rows_of)
        rows = np.array([rows_of.get(int(i), pad) for i in ids], dtype=np.intp)
        steps = t + 1 + np.arange(horizon)
        inside = steps < pose.shape[1]
        steps = np.minimum(steps, pose.shape[1] - 1)
        fut = pose[rows][:, steps, :2]
        ok = valid[rows][:, steps] & inside[None, :] & valid[rows, t][:, None]
        local = to_local(fut, pose[rows, t][:, None, :])
        return np.where(ok[..., None], local, 0.0), ok
