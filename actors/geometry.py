"""Frames and the Frenet reference path. All functions are vectorized over leading axes."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
ArrayLike = Array | float


def values_equal(a: object, b: object) -> bool:
    """Equality of dataclass-like objects whose fields may hold numpy arrays."""
    if type(a) is not type(b):
        return False
    da, db = vars(a), vars(b)
    return da.keys() == db.keys() and all(
        np.array_equal(da[k], db[k]) if isinstance(da[k], np.ndarray) else da[k] == db[k] for k in da
    )


def wrap_angle(a: NDArray[np.floating]) -> NDArray[np.floating]:
    """Map angles to [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def rotate(points: Array, angle: Array) -> Array:
    """Points or vectors (..., 2) rotated by `angle` (...) about the origin."""
    c, s = np.cos(angle), np.sin(angle)
    x, y = points[..., 0], points[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def to_local(points: Array, origin: Array) -> Array:
    """Express world points (..., 2) in frames given by origin poses (..., 3) = (x, y, heading)."""
    return rotate(points - origin[..., :2], -origin[..., 2])


def to_global(points: Array, origin: Array) -> Array:
    """Inverse of `to_local`."""
    return rotate(points, origin[..., 2]) + origin[..., :2]


def relative_poses(poses: Array) -> Array:
    """Pose of every token j in the frame of every token i: (T, 3) -> (T, T, 3) = (dx, dy, dheading)."""
    xy = to_local(poses[None, :, :2], poses[:, None, :])
    dh = wrap_angle(poses[None, :, 2] - poses[:, None, 2])
    return np.concatenate([xy, dh[..., None]], axis=-1)


class ReferencePath:
    """A polyline with arc length; (s, l) <-> (x, y) with l positive to the left of travel.

    Positions are exact for the piecewise-linear path, so the planner's ego model and the simulated
    ego agree to floating point. Beyond the last point the path continues straight.
    """

    def __init__(self, points: Array, speed_limits: Array | None = None, lateral_bounds: Array | None = None) -> None:
        pts = np.asarray(points, dtype=np.float64)
        keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6]
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("a reference path needs at least two distinct points")
        seg = np.diff(pts, axis=0)
        self.points = pts
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.seg_dir = seg / self.seg_len[:, None]
        self.seg_heading = np.arctan2(self.seg_dir[:, 1], self.seg_dir[:, 0])
        self.s_points = np.r_[0.0, np.cumsum(self.seg_len)]
        self.length = float(self.s_points[-1])
        self.interior = self.s_points[1:-1]
        """Interior breakpoints: `searchsorted(interior, s, 'right')` is the segment of s."""
        # curvature per segment from the heading change at its start vertex (0 on the first)
        turn = wrap_angle(np.diff(self.seg_heading))
        self.seg_curvature = np.r_[0.0, turn / (0.5 * (self.seg_len[:-1] + self.seg_len[1:]))]
        limits = np.full(len(pts), np.inf) if speed_limits is None else np.asarray(speed_limits)[keep]
        self.speed_limits = limits.astype(np.float64)
        # drivable lateral range (l_min, l_max) per point: where the road ends beside the route
        bounds = np.tile([-np.inf, np.inf], (len(keep), 1)) if lateral_bounds is None else np.asarray(lateral_bounds)
        self.l_min = bounds[keep, 0].astype(np.float64)
        self.l_max = bounds[keep, 1].astype(np.float64)
        n = len(self.seg_len)
        # one row per segment with everything a point on the path needs, so the planner's compiled
        # rollout does one lookup per step (columns: `actors.planner.kernels`)
        self.table = np.column_stack(
            [self.points[:-1], self.seg_dir, self.s_points[:-1], self.seg_heading, self.seg_curvature]
            + [self.speed_limits[:n], self.l_min[:n], self.l_max[:n]]
        )

    def __eq__(self, other: object) -> bool:
        return values_equal(self, other)

    __hash__ = None  # type: ignore[assignment]

    def _segment(self, s: ArrayLike) -> NDArray[np.intp]:
        # searching the interior breakpoints maps s < 0 to segment 0 and s > length to the last one
        return np.searchsorted(self.interior, s, side="right")

    def position(self, s: ArrayLike, l: ArrayLike = 0.0) -> Array:
        """Cartesian (..., 2) of Frenet coordinates."""
        s = np.asarray(s, dtype=np.float64)
        i = self._segment(s)
        d = self.seg_dir[i]
        base = self.points[i] + d * (s - self.s_points[i])[..., None]
        normal = np.stack([-d[..., 1], d[..., 0]], axis=-1)
        return base + normal * np.asarray(l, dtype=np.float64)[..., None]

    def heading(self, s: ArrayLike) -> Array:
        """Path tangent heading at arc length s."""
        return self.seg_heading[self._segment(np.asarray(s, dtype=np.float64))]

    def curvature(self, s: ArrayLike) -> Array:
        return self.seg_curvature[self._segment(np.asarray(s, dtype=np.float64))]

    def speed_limit(self, s: ArrayLike) -> Array:
        return self.speed_limits[self._segment(np.asarray(s, dtype=np.float64))]

    def project(self, xy: Array) -> tuple[Array, Array]:
        """Frenet (s, l) of world points (..., 2): the closest point over all segments."""
        xy = np.asarray(xy, dtype=np.float64)
        flat = xy.reshape(-1, 2)
        rel = flat[:, None, :] - self.points[None, :-1, :]
        t = np.einsum("nkd,kd->nk", rel, self.seg_dir)
        # the first and last segments extend to infinity so points beyond the ends project there
        lo = np.zeros_like(self.seg_len)
        hi = self.seg_len.copy()
        lo[0], hi[-1] = -np.inf, np.inf
        t = np.clip(t, lo, hi)
        foot = self.points[None, :-1, :] + t[..., None] * self.seg_dir[None]
        dist = np.linalg.norm(flat[:, None, :] - foot, axis=-1)
        k = np.argmin(dist, axis=1)
        n = np.arange(len(flat))
        d = self.seg_dir[k]
        off = flat - foot[n, k]
        lat = d[:, 0] * off[:, 1] - d[:, 1] * off[:, 0]
        s = self.s_points[k] + t[n, k]
        return s.reshape(xy.shape[:-1]), lat.reshape(xy.shape[:-1])
