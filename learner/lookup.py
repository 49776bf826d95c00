"""Lookups of points among the observed waypoints, compiled: the lane refinement's features
(`learner.models.lane_refine.lane_features`) and the nearest waypoint (`learner.drivable`).

Why compiled: each point ranks its polylines on their coarse waypoints, then weighs the waypoints
of the nearest few. In torch that is a dozen tensor operations, each materialising (rows, points,
candidates) intermediates, so an actor's decision (8 agents x 48 points) paid their per-call
overhead and the learner's hindsight (thousands of rows) their memory traffic. The lookup carries
no gradient, so it needs nothing from autograd: one loop per point does the same arithmetic in
registers. The nearest waypoint is found the same way (the distance to it is then taken in torch,
with a graph). Distances are exact squared differences (not cdist's matrix-product form), ties
go to the lower index, and sums are taken in float64.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from common.jit import jit

F32 = NDArray[np.float32]
NEGLIGIBLE = -40.0
"""A waypoint whose softmax logit is this far below the best one's weighs under 5e-18 of it:
below float32's resolution of the result, so its exponential is not taken."""


@jit
def point_features(
    q: F32,
    local: F32,
    valid: NDArray[np.bool_],
    source: NDArray[np.int64],
    frame: NDArray[np.float64],
    present: NDArray[np.bool_],
    coarse_every: int,
    k: int,
    sigma: float,
    far: float,
    away: float,
) -> F32:
    """(R, Q, 2) points of R agents in their frames -> (R, Q, 5): offset to the Gaussian-weighted
    waypoints of the `k` polylines whose every `coarse_every`-th waypoint comes nearest, their
    weighted direction, and the nearest of those waypoints' distance; metres / 5, distances
    clamped at `far`. Waypoints: tables `local` (S, N_m, N_w, 4: x, y, direction cos, sin) each in
    a source frame, their validity (S, N_m, N_w); agent r reads table `source[r]`, each polyline
    m of it moved into its frame by the pose `frame[r, m]` (x, y, heading) of that polyline's
    source frame in it. A missing waypoint stands `away` (its weight is then 0); an agent not
    `present`, or whose table has no waypoint, reads as `far` at every point."""
    r_n, q_n = q.shape[0], q.shape[1]
    n_m, n_w = local.shape[1], local.shape[2]
    n_c = (n_w + coarse_every - 1) // coarse_every
    out = np.zeros((r_n, q_n, 5), np.float32)
    inv = -1.0 / (2.0 * sigma * sigma)
    lines = np.empty(k, np.int64)
    best = np.empty(k)
    d2 = np.empty(k * n_w)
    tab = np.empty((n_m, n_w, 4))  # the agent's table, in its frame
    coarse = np.empty((n_m * n_c, 2))
    # per table, not per agent: its directions as unit vectors, and whether it has any waypoint
    unit = np.empty((local.shape[0], n_m, n_w, 2))
    seen = np.zeros(local.shape[0], np.bool_)
    for t in range(local.shape[0]):
        for m in range(n_m):
            for w in range(n_w):
                dc, ds = float(local[t, m, w, 2]), float(local[t, m, w, 3])
                norm = math.hypot(dc, ds)
                if norm > 0.0:
                    dc, ds = dc / norm, ds / norm
                unit[t, m, w, 0], unit[t, m, w, 1] = dc, ds
                seen[t] = seen[t] or valid[t, m, w]
    for r in range(r_n):
        t = source[r]
        if not (present[r] and seen[t]):
            for i in range(q_n):
                out[r, i, 4] = far / 5.0
            continue
        for m in range(n_m):
            c, s = math.cos(float(frame[r, m, 2])), math.sin(float(frame[r, m, 2]))
            ox, oy = float(frame[r, m, 0]), float(frame[r, m, 1])
            for w in range(n_w):
                x, y = float(local[t, m, w, 0]), float(local[t, m, w, 1])
                dc, ds = unit[t, m, w, 0], unit[t, m, w, 1]
                if valid[t, m, w]:
                    tab[m, w, 0], tab[m, w, 1] = ox + c * x - s * y, oy + s * x + c * y
                else:
                    tab[m, w, 0], tab[m, w, 1] = away, away
                tab[m, w, 2], tab[m, w, 3] = c * dc - s * ds, s * dc + c * ds
            for j in range(n_c):  # the coarse waypoints, contiguous for every point's scan
                coarse[m * n_c + j, 0] = tab[m, j * coarse_every, 0]
                coarse[m * n_c + j, 1] = tab[m, j * coarse_every, 1]
        for i in range(q_n):
            px, py = float(q[r, i, 0]), float(q[r, i, 1])
            for j in range(k):
                best[j], lines[j] = np.inf, -1
            for m in range(n_m):
                d = np.inf
                for j in range(m * n_c, (m + 1) * n_c):
                    dx, dy = coarse[j, 0] - px, coarse[j, 1] - py
                    d = min(d, dx * dx + dy * dy)
                if d < best[k - 1]:  # insert, keeping the k best ascending (ties: lower index first)
                    j = k - 1
                    while j > 0 and d < best[j - 1]:
                        best[j], lines[j] = best[j - 1], lines[j - 1]
                        j -= 1
                    best[j], lines[j] = d, m
            near = np.inf
            n = 0
            for j in range(k):
                if lines[j] < 0:
                    continue
                for w in range(n_w):
                    dx, dy = tab[lines[j], w, 0] - px, tab[lines[j], w, 1] - py
                    d2[n] = dx * dx + dy * dy
                    near = min(near, d2[n])
                    n += 1
            total = mx = my = mc = ms = 0.0
            n = 0
            for j in range(k):
                if lines[j] < 0:
                    continue
                for w in range(n_w):
                    x = (d2[n] - near) * inv
                    n += 1
                    if x < NEGLIGIBLE:
                        continue
                    e = math.exp(x)
                    total += e
                    mx += e * tab[lines[j], w, 0]
                    my += e * tab[lines[j], w, 1]
                    mc += e * tab[lines[j], w, 2]
                    ms += e * tab[lines[j], w, 3]
            out[r, i, 0] = min(max(mx / total - px, -far), far) / 5.0
            out[r, i, 1] = min(max(my / total - py, -far), far) / 5.0
            out[r, i, 2] = mc / total
            out[r, i, 3] = ms / total
            out[r, i, 4] = min(math.sqrt(near), far) / 5.0
    return out


@jit
def nearest_index(points: F32, waypoints: F32, valid: NDArray[np.bool_]) -> NDArray[np.int64]:
    """(N, K, 2) points, (N, W, 2) waypoints and their validity (N, W) -> (N, K): the index of
    each point's nearest valid waypoint of its row (0 where the row has none)."""
    n_r, n_k, n_w = points.shape[0], points.shape[1], waypoints.shape[1]
    out = np.zeros((n_r, n_k), np.int64)
    for r in range(n_r):
        for i in range(n_k):
            px, py = float(points[r, i, 0]), float(points[r, i, 1])
            best = np.inf
            for w in range(n_w):
                if valid[r, w]:
                    dx, dy = float(waypoints[r, w, 0]) - px, float(waypoints[r, w, 1]) - py
                    d = dx * dx + dy * dy
                    if d < best:
                        best, out[r, i] = d, w
    return out
