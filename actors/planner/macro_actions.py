"""The 11 macro-actions and their exact Frenet rollouts, vectorized over siblings.

a in {-4, -2, 0, 1, 3} m/s^2, lateral speed v_l in {-1, 0, 1} m/s only for a in {-2, 0, 1}. A
rollout integrates the same model as `KinematicEgo.step` (speed clamped at zero), in closed form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from actors.geometry import ReferencePath
from common.layout import NUM_OPTIONS, OPTIONS

F = NDArray[np.float64]
__all__ = ["NUM_OPTIONS", "OPTIONS", "Segment", "option_trajectory", "rollout"]
_A = OPTIONS[:, 0:1]
_VL = OPTIONS[:, 1:2]
# time to standstill = v0 * _STOP_RATE + _NO_STOP (braking options stop, the others never do)
_STOP_RATE = np.where(_A < 0, 1.0 / np.where(_A < 0, -_A, 1.0), 0.0)
_NO_STOP = np.where(_A < 0, 0.0, 1e9)
_ACCELERATES = _A > 0


@dataclass
class Segment:
    """States of K rollouts over T_o steps (after each step), Frenet and Cartesian."""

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

    def last(self) -> tuple[F, F, F, F]:
        return self.s[:, -1], self.l[:, -1], self.v[:, -1], self.acc[:, -1]


def rollout(
    path: ReferencePath, s0: F | float, l0: F | float, v0: F | float, options: F, steps: int, dt: float
) -> Segment:
    """K rollouts under options (K, 2) = (acceleration, lateral speed), from one state (floats) or
    from K states ((K,) arrays)."""
    tau = _tau(steps, dt)
    if isinstance(s0, np.ndarray):
        s0, l0, v0 = s0[:, None], np.asarray(l0)[:, None], np.asarray(v0)[:, None]
    if options is OPTIONS:
        a, v_l, rate, no_stop, accelerates = _A, _VL, _STOP_RATE, _NO_STOP, _ACCELERATES
    else:
        a, v_l = options[:, 0:1], options[:, 1:2]
        rate = np.where(a < 0, 1.0 / np.where(a < 0, -a, 1.0), 0.0)
        no_stop, accelerates = np.where(a < 0, 0.0, 1e9), a > 0
    # braking stops at v = 0 and stays there (no reversing), like frenet_step applied step by step
    te = np.minimum(tau, v0 * rate + no_stop)
    s = s0 + te * (v0 + 0.5 * a * te)
    v = np.maximum(0.0, v0 + a * te)
    acc = a * ((v > 0.0) | accelerates)
    l = l0 + v_l * tau
    x, y, path_heading, kappa, limit, offroad = path.frame(s, l)
    heading = path_heading + np.arctan2(v_l, np.maximum(v, 1.0))
    return Segment(s, l, v, acc, x, y, heading, kappa, limit, offroad)


def option_trajectory(path: ReferencePath, s: float, l: float, v: float, option: int, steps: int, dt: float) -> F:
    """The ego's (steps, 3) world x, y, heading under one option: its planned short-term trajectory."""
    seg = rollout(path, s, l, v, OPTIONS[option : option + 1], steps, dt)
    return np.stack([seg.x[0], seg.y[0], seg.heading[0]], axis=-1)


_TAU: dict[tuple[int, float], F] = {}


def _tau(steps: int, dt: float) -> F:
    key = (steps, dt)
    if key not in _TAU:
        _TAU[key] = dt * np.arange(1, steps + 1, dtype=np.float64)[None, :]
    return _TAU[key]
