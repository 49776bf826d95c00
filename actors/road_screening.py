"""highway-env's two pairwise tests, screened in plain floats: the same answers at a fraction of the cost.

Every road step tests every pair of vehicles for a collision (`RoadObject.handle_collisions`: a
spherical pre-check, then polygons), and a `RegulatedRoad` tests every pair for a possible conflict
twice a second (`RegulatedRoad.is_conflict_possible`: both vehicles' routes predicted at constant
speed over 11 instants, `position_heading_along_route` on 2-vectors per instant and pair, then a
spherical pre-check per instant, then rotated rectangles). Almost every pair is far apart, and
highway-env spends its time proving it with numpy on 2-vectors.

Here a pair is first screened in floats: distances against highway-env's own thresholds plus a
margin (`SCREEN_MARGIN_M`), on predicted routes computed once per vehicle and enforcement rather
than once per pair. A pair the screen cannot clear by the margin goes to highway-env's own test,
unchanged. So the screen only has to be close to highway-env's arithmetic (to far under a
millimetre), not bit-equal with it, and every answer is highway-env's. A vehicle whose prediction
is not `ControlledVehicle`'s, or a lane without a float form, is never screened.
`tests/test_road_screening.py` holds both tests equal to highway-env's for every pair of episodes of
every template, in both traffic modes.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import numpy as np
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.objects import RoadObject

from actors.mixins import mix_into
from actors.road_queries import FloatLaneIndex

SCREEN_MARGIN_M = 1e-3
"""How far beyond highway-env's threshold a pair must be for the screen to clear it (m): far above
the floats' disagreement with numpy (ulps of coordinates of a few hundred metres)."""

Trajectory = list[tuple[float, float]]


def route_positions(network: FloatLaneIndex, vehicle: Any, times: Sequence[float]) -> Trajectory | None:
    """`ControlledVehicle.predict_trajectory_constant_speed`'s positions in floats (as
    `RoadNetwork.position_heading_along_route` walks the route); None where it cannot be screened."""
    if type(vehicle).predict_trajectory_constant_speed is not ControlledVehicle.predict_trajectory_constant_speed:
        return None
    here = network.float_of(vehicle.lane)
    if here is None:
        return None
    s0 = here.coordinates(*vehicle.position.tolist())[0]
    _from, _to, _id = vehicle.lane_index
    same_id = _id if _id < len(network.graph[_from][_to]) else 0
    lanes = []
    for index in vehicle.route or [vehicle.lane_index]:
        # a route names a road but not always its lane: highway-env keeps the current lane's id
        try:
            lane = network.get_lane(index if index[2] is not None else (index[0], index[1], same_id))
        except (KeyError, IndexError):  # highway-env's walk may end before it: leave it to highway-env
            return None
        float_form = network.float_of(lane)
        if float_form is None:
            return None
        lanes.append(float_form)
    speed = float(vehicle.speed)
    out = []
    for t in times:
        s, k = s0 + speed * t, 0
        while k < len(lanes) - 1 and s > lanes[k].length:
            s -= lanes[k].length
            k += 1
        out.append(lanes[k].position(s, 0.0))
    return out


def far_apart(a: Trajectory, b: Trajectory, distance: float) -> bool:
    """Every instant's positions farther apart than `distance` by the screen's margin."""
    limit = (distance + SCREEN_MARGIN_M) ** 2
    for (x1, y1), (x2, y2) in zip(a, b, strict=True):
        dx, dy = x2 - x1, y2 - y1
        if dx * dx + dy * dy <= limit:
            return False
    return True


class ScreenedCollisions(RoadObject):  # type: ignore[misc]
    """Mixin over a highway-env vehicle class: `handle_collisions` returns at once for a pair its
    spherical pre-check would clear by the margin (that pre-check is then its only effect). A
    `RoadObject` itself, as a plain mixin would not give a vehicle's instance layout."""

    def handle_collisions(self, other: Any, dt: float = 0) -> None:
        if not self.clears(other, dt):
            super().handle_collisions(other, dt)

    def clears(self, other: Any, dt: float) -> bool:
        """`_is_colliding`'s pre-check passes by the margin: the two cannot touch within `dt`."""
        (x, y), (ox, oy) = self.position.tolist(), other.position.tolist()
        reach = (self.diagonal + other.diagonal) / 2 + self.speed * dt + SCREEN_MARGIN_M
        return reach > 0 and (ox - x) ** 2 + (oy - y) ** 2 > reach * reach


class ScreenedRoad:
    """Mixin over a highway-env road class: its vehicles' collision tests screened, and on a
    `RegulatedRoad` its right-of-way test screened on routes predicted once per enforcement."""

    vehicles: list[Any]
    network: Any
    _routes: dict[tuple[int, int, float], Trajectory | None] | None = None

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:  # spawned since the last step, or new to the road
            mix_into(vehicle, ScreenedCollisions)
        super().step(dt)  # type: ignore[misc]

    def enforce_road_rules(self) -> None:
        # a vehicle's prediction reads its position, speed, lane and route, which enforcement does
        # not change (it only sets target speeds), so one prediction serves all its pairs
        self._routes = {}
        try:
            super().enforce_road_rules()  # type: ignore[misc]
        finally:
            self._routes = None

    def is_conflict_possible(self, v1: Any, v2: Any, horizon: int = 3, step: float = 0.25) -> bool:
        a, b = self._route(v1, horizon, step), self._route(v2, horizon, step)
        if a is not None and b is not None and far_apart(a, b, v1.LENGTH):
            return False
        return bool(super().is_conflict_possible(v1, v2, horizon, step))  # type: ignore[misc]

    def _route(self, vehicle: Any, horizon: int, step: float) -> Trajectory | None:
        if self._routes is None or not isinstance(self.network, FloatLaneIndex):
            return None
        key = (id(vehicle), horizon, step)
        if key not in self._routes:
            self._routes[key] = route_positions(self.network, vehicle, instants(horizon, step))
        return self._routes[key]


@functools.cache
def instants(horizon: int, step: float) -> tuple[float, ...]:
    """highway-env's prediction instants in `is_conflict_possible`, made once per (horizon, step)."""
    return tuple(np.arange(step, horizon, step).tolist())


def use_screened_tests(road: Any) -> None:
    """Give this one road instance, and the vehicles it steps, the screened tests (their classes
    stay untouched)."""
    mix_into(road, ScreenedRoad)
