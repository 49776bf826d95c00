"""The 11 macro-actions and their exact Frenet rollouts, vectorized over siblings.

a in {-4, -2, 0, 1, 3} m/s^2, lateral speed v_l in {-1, 0, 1} m/s only for a in {-2, 0, 1}. A
rollout integrates the same model as `KinematicEgo.step` (speed clamped at zero), in closed form
(`kernels.rollout_states`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from actors.geometry import ReferencePath
from actors.planner.kernels import rollout_states
from common.layout import NUM_OPTIONS, OPTIONS

F = NDArray[np.float64]
__all__ = ["NUM_OPTIONS", "OPTIONS", "Segment", "option_trajectory", "plan_trajectory", "rollout"]


@dataclass
class Segment:
    """States of K rollouts over T_o steps (after each step), Frenet and Cartesian: views of the
    rows of `states` (10, K, T), in the order of `kernels.ROLLOUT_FIELDS`."""

    states: F
    s: F  # (K, T)
    l: F
    v: F
    acc: F  # applied acceleration (0 once stopped)
    x: F
    y: F
    heading: F
    curvature: F  # of the reference path at s
    speed_limit: F
    offroad: NDArray[np.bool_]  # l outside the road's lateral bounds (vehicle centre)

    @classmethod
    def of(cls, states: F) -> Segment:
        s, l, v, acc, x, y, heading, curvature, limit, offroad = states
        return cls(states, s, l, v, acc, x, y, heading, curvature, limit, offroad > 0.5)

    def last(self) -> tuple[F, F, F, F]:
        return self.s[:, -1], self.l[:, -1], self.v[:, -1], self.acc[:, -1]


def rollout(
    path: ReferencePath, s0: F | float, l0: F | float, v0: F | float, options: F, steps: int, dt: float
) -> Segment:
    """K rollouts under options (K, 2) = (acceleration, lateral speed), from one state (floats) or
    from K states ((K,) arrays)."""
    k = len(options)
    s, l, v = (np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=np.float64), (k,))) for x in (s0, l0, v0))
    opts = np.ascontiguousarray(options, dtype=np.float64)  # OPTIONS itself passes through uncopied
    return Segment.of(rollout_states(path.table, path.interior, s, l, v, opts, steps, dt))


def option_trajectory(path: ReferencePath, s: float, l: float, v: float, option: int, steps: int, dt: float) -> F:
    """The ego's (steps, 3) world x, y, heading under one option: its planned short-term trajectory."""
    return plan_trajectory(path, s, l, v, [option], steps, dt)


def plan_trajectory(path: ReferencePath, s: float, l: float, v: float, options: list[int], steps: int, dt: float) -> F:
    """The ego's (len(options) * steps, 3) world x, y, heading under options one after another (a
    search's most visited sequence)."""
    parts = []
    for option in options:
        seg = rollout(path, s, l, v, OPTIONS[option : option + 1], steps, dt)
        parts.append(np.stack([seg.x[0], seg.y[0], seg.heading[0]], axis=-1))
        s, l, v = (float(x[0]) for x in seg.last()[:3])
    return np.concatenate(parts)
