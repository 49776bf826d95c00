"""Our two vehicle classes inside highway-env: reactive agents with hidden intentions, and the ego.

highway-env's intersection env writes IDM parameters onto the *class* named in
`other_vehicles_type` (DISTANCE_WANTED, COMFORT_ACC_*), which would leak into every later scenario
of the process. `IntentionVehicle` therefore sets every behaviour parameter as an *instance*
attribute from the active template's profile, so class attributes are never read.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from actors.geometry import ReferencePath


@dataclass(frozen=True)
class BehaviourProfile:
    """The template's driving style plus the ranges hidden intentions are drawn from."""

    distance_wanted: float
    comfort_acc_max: float
    comfort_acc_min: float
    desired_speed_factor: tuple[float, float]
    time_headway_s: tuple[float, float]
    politeness: tuple[float, float]


class IntentionVehicle(IDMVehicle):
    """An IDM/MOBIL vehicle whose route, desired speed, headway and politeness are hidden intentions.

    The draws use the road's RNG, which highway-env seeds from the scenario seed, so a scenario seed
    fixes every intention. `target_speed` is the intention-scaled version of whatever highway-env
    assigns (lane speed limit after yielding, 0 while yielding), so the desired speed persists.
    """

    profile: ClassVar[BehaviourProfile | None] = None

    def __init__(self, road: Any, position: Any, *args: Any, **kwargs: Any) -> None:
        self._speed_factor = 1.0
        super().__init__(road, position, *args, **kwargs)
        profile = type(self).profile
        if profile is None:
            raise RuntimeError("IntentionVehicle.profile must be set by the scenario before reset")
        rng = road.np_random
        self.DISTANCE_WANTED = profile.distance_wanted
        self.COMFORT_ACC_MAX = profile.comfort_acc_max
        self.COMFORT_ACC_MIN = profile.comfort_acc_min
        self.TIME_WANTED = float(rng.uniform(*profile.time_headway_s))
        self.POLITENESS = float(rng.uniform(*profile.politeness))
        base = self.target_speed
        self._speed_factor = float(rng.uniform(*profile.desired_speed_factor))
        self.target_speed = base
        # drawn here, applied if highway-env calls randomize_behavior: a spawn it then refuses (too
        # close to a vehicle) consumes the same random numbers as one it accepts, so one blocked
        # spawn point does not change every later vehicle of the scenario
        self._delta = float(rng.uniform(*self.DELTA_RANGE))
        self.ego_influenced = False
        """Whether this vehicle's decisions have read the ego (set by `actors.traffic`)."""

    def randomize_behavior(self) -> None:
        self.DELTA = self._delta

    @property  # type: ignore[override]
    def target_speed(self) -> float:
        return self._target_speed

    @target_speed.setter
    def target_speed(self, value: float) -> None:
        self._target_speed = float(value) * self._speed_factor

    def intention(self) -> dict[str, Any]:
        """The hidden state the belief must infer (for analysis; never part of an observation)."""
        return {
            "destination": self.route[-1][1] if self.route else None,
            "desired_speed_factor": self._speed_factor,
            "time_headway_s": self.TIME_WANTED,
            "politeness": self.POLITENESS,
        }


class KinematicEgo(Vehicle):
    """The ego, moved exactly along a reference path by Frenet commands (acceleration, lateral speed).

    One step of a macro-action integrates s'' = a, l' = v_l over dt with speed clamped at zero,
    which is the same model the planner rolls out, so the planner's ego prediction is exact.
    """

    def __init__(self, road: Any, path: ReferencePath, s: float, l: float, speed: float) -> None:
        self.path = path
        self.s, self.l, self.v = float(s), float(l), max(0.0, float(speed))
        self.acc = 0.0
        self.lat_speed = 0.0
        self._command = (0.0, 0.0)
        super().__init__(road, path.position(self.s, self.l), float(path.heading(self.s)), self.v)
        self.target_speed = self.v
        self.route = None
        self._sync_pose()

    def command(self, acceleration: float, lateral_speed: float) -> None:
        self._command = (float(acceleration), float(lateral_speed))

    def act(self, action: Any = None) -> None:
        """highway-env's action types call this; the ego only follows `command`."""

    def step(self, dt: float) -> None:
        if getattr(self, "impact", None) is not None:
            # highway-env marks a contact it foresees within the next step as an impact, which
            # crashes any vehicle on its next step; the ego stays on its path but crashes the same
            self.crashed = True
            self.impact: Any = None
        a, v_l = self._command
        self.s, self.v, _ = frenet_step(self.s, self.v, a, dt)
        self.acc = a if self.v > 0.0 or a > 0.0 else 0.0
        self.l += v_l * dt
        self.lat_speed = v_l
        self.target_speed = self.v
        self._sync_pose()

    def _sync_pose(self) -> None:
        self.position = self.path.position(self.s, self.l)
        self.heading = float(self.path.heading(self.s) + np.arctan2(self.lat_speed, max(self.v, 1.0)))
        self.speed = float(np.hypot(self.v, self.lat_speed))
        self.on_state_update()

    def predict_trajectory_constant_speed(self, times: np.ndarray) -> tuple[list[Any], list[float]]:
        """Used by highway-env's right-of-way rules; Vehicle's default deep-copies the whole road."""
        s = self.s + self.v * np.asarray(times)
        pos = self.path.position(s, self.l)
        return list(pos), list(self.path.heading(s))


def frenet_step(s: Any, v: Any, a: Any, dt: float) -> tuple[Any, Any, Any]:
    """Longitudinal step with speed clamped at zero: returns (s', v', time moving). Vectorized."""
    v = np.asarray(v, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    # time until standstill when braking; no motion backwards
    t_move = np.where(a < 0.0, np.minimum(dt, v / np.maximum(-a, 1e-9)), dt)
    s_next = s + v * t_move + 0.5 * a * t_move**2
    v_next = np.maximum(0.0, v + a * t_move)
    if v_next.ndim == 0:
        return float(s_next), float(v_next), float(t_move)
    return s_next, v_next, t_move
