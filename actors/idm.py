"""A conflict-aware IDM along the ego's reference path, shared by the expert and the IDM baseline.

Both follow their path with the Intelligent Driver Model and treat the first place where another
vehicle's *foreseen* positions cross the path ahead (before the ego gets there) as a standing
obstacle. They differ only in what they foresee: the privileged expert uses each vehicle's true
route (a hidden intention), the IDM baseline extrapolates the observed velocity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from actors.geometry import ReferencePath

F = NDArray[np.float64]


@dataclass(frozen=True)
class IDMParams:
    acc_max: float = 2.0
    """Maximum acceleration (m/s^2)."""
    comfort_brake: float = 3.0
    """Comfortable deceleration b (m/s^2)."""
    max_brake: float = 6.0
    """Hardest braking the controller asks for (m/s^2)."""
    time_headway: float = 1.5
    """Desired time gap T (s)."""
    jam_distance: float = 3.0
    """Minimum bumper gap s0 (m)."""
    delta: float = 4.0
    """Acceleration exponent."""
    lookahead_m: float = 60.0
    """How far along the path conflicts are searched."""
    conflict_radius_m: float = 3.0
    """A foreseen position closer than this to the path (centre to centre) blocks it."""
    yield_margin_s: float = 1.5
    """Yield if the other vehicle reaches the conflict before the ego plus this margin."""


def idm_acceleration(v: float, v0: float, gap: float, v_lead: float, p: IDMParams) -> float:
    free = 1.0 - (v / max(v0, 0.1)) ** p.delta
    if not np.isfinite(gap):
        return float(np.clip(p.acc_max * free, -p.max_brake, p.acc_max))
    s_star = p.jam_distance + max(
        0.0, v * p.time_headway + v * (v - v_lead) / (2 * np.sqrt(p.acc_max * p.comfort_brake))
    )
    acc = p.acc_max * (free - (s_star / max(gap, 0.1)) ** 2)
    return float(np.clip(acc, -p.max_brake, p.acc_max))


def conflict_idm(
    path: ReferencePath,
    s: float,
    v: float,
    ego_length: float,
    futures: F,
    times: F,
    p: IDMParams,
) -> float:
    """Acceleration for an ego at (s, v) on `path` given others' foreseen positions.

    futures: (K, H, 2) world positions of K vehicles at `times` (H,), times[0] = 0 (now).
    A vehicle on the path ahead now is a leader (its speed along the path counts); one whose
    foreseen positions cross the path later is a standing obstacle at the crossing, unless the ego
    gets there first or can no longer stop before it.
    """
    v0 = float(path.speed_limit(s))
    if len(futures) == 0:
        return idm_acceleration(v, v0, np.inf, 0.0, p)
    grid = s + np.arange(0.0, p.lookahead_m, 1.0)
    q = path.position(grid)  # (G, 2)
    d = np.linalg.norm(futures[:, :, None, :] - q[None, None, :, :], axis=-1)  # (K, H, G)
    hit = d < p.conflict_radius_m
    # vehicles already beside or behind the ego on its path are followers, not obstacles
    s_now, l_now = path.project(futures[:, 0, :])
    behind = (s_now < s + 0.5 * ego_length) & (np.abs(l_now) < p.conflict_radius_m)
    hit[behind] = False
    any_hit = hit.any(axis=1)  # (K, G)
    best_gap, best_lead = np.inf, 0.0
    stop_dist = v * v / (2 * p.max_brake)
    for k in np.flatnonzero(any_hit.any(axis=1)):
        g = int(np.argmax(any_hit[k]))
        gap = grid[g] - s - 0.5 * ego_length - p.conflict_radius_m
        if hit[k, 0].any():
            # on the path now: follow it with its speed along the path
            if len(times) > 1:
                vel = (futures[k, 1] - futures[k, 0]) / (times[1] - times[0])
                heading = path.heading(grid[g])
                v_lead = float(max(0.0, vel @ np.array([np.cos(heading), np.sin(heading)])))
            else:
                v_lead = 0.0
        else:
            if np.linalg.norm(futures[k, -1] - futures[k, 0]) < 0.5:
                continue  # standing off the path: it blocks nothing (and often yields to us)
            t_other = float(times[int(np.argmax(hit[k, :, g]))])
            dist = grid[g] - s
            t_ego = (np.sqrt(v * v + 2 * p.acc_max * dist) - v) / p.acc_max
            if t_other > t_ego + p.yield_margin_s or dist < stop_dist:
                continue
            v_lead = 0.0
        if gap < best_gap:
            best_gap, best_lead = gap, v_lead
    return idm_acceleration(v, v0, best_gap, best_lead, p)


def constant_velocity_futures(pose: F, speed: F, times: F) -> F:
    """(K, 3) poses and (K,) speeds -> (K, H, 2) straight-line positions at `times`."""
    direction = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)
    return pose[:, None, :2] + direction[:, None, :] * (speed[:, None, None] * times[None, :, None])
