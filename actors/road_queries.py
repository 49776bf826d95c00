"""highway-env's two per-vehicle road queries in plain floats: the same answers at a fraction of the cost.

Every vehicle asks two things of the road on every step: which lane it is on
(`RoadNetwork.get_closest_lane_index`, from `Vehicle.on_state_update`: a weighted distance to every
lane of the network) and who is ahead and behind it (`Road.neighbour_vehicles`, from each IDM and
MOBIL decision: every other vehicle projected onto the searched lanes). highway-env answers both
with numpy operations on 2-vectors, whose call overhead is most of a busy road's step. Here the
same loops run with each lane's `local_coordinates` and `heading_at` written in Python floats:
the same IEEE operations in the same order (a 2-vector `np.dot` is its two products summed,
`np.linalg.norm` the root of its squares; `math`'s sin, cos, atan and atan2 are the C library's,
as numpy's scalar ones), so every distance, comparison and tie is bit-equal. A lane type other
than the templates' straight, sine and circular lanes, or another network class, keeps
highway-env's own code. `tests/test_road_queries.py` holds both queries equal to highway-env's
for every vehicle of episodes of every template, in both traffic modes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.road import RoadNetwork
from highway_env.vehicle.objects import Landmark

from actors.mixins import mix_into

ON_LANE_MARGIN = 1  # highway-env's margin for a neighbour on a lane


def wrap_to_pi(x: float) -> float:
    """highway-env's `utils.wrap_to_pi` on a float."""
    return ((x + math.pi) % (2 * math.pi)) - math.pi


@dataclass(frozen=True)
class FloatLane:
    """One lane's geometry as float functions."""

    coordinates: Callable[[float, float], tuple[float, float]]
    """(x, y) -> `lane.local_coordinates`."""
    position: Callable[[float, float], tuple[float, float]]
    """(s, r) -> `lane.position`."""
    heading_at: Callable[[float], float]
    """s -> `lane.heading_at`."""
    length: float
    half_width: float
    """Half the lane's (constant) width, highway-env's `on_lane` test."""
    vehicle_length: float

    def distance_with_heading(self, x: float, y: float, heading: float | None) -> float:
        """`AbstractLane.distance_with_heading` (its `distance` without a heading)."""
        s, r = self.coordinates(x, y)
        d = abs(r) + max(s - self.length, 0) + max(0 - s, 0)
        return d if heading is None else d + 1.0 * abs(wrap_to_pi(heading - self.heading_at(s)))

    def neighbour_on(self, s: float, lat: float) -> bool:
        """`lane.on_lane` with the margin `Road.neighbour_vehicles` gives it."""
        margin = self.vehicle_length
        return abs(lat) <= self.half_width + ON_LANE_MARGIN and -margin <= s < self.length + margin


def float_lane(lane: AbstractLane) -> FloatLane | None:
    """`lane` as float functions; None for a lane type without them here."""
    kind = type(lane)
    if kind is StraightLane or kind is SineLane:
        sx, sy = lane.start.tolist()
        ux, uy = lane.direction.tolist()
        lx, ly = lane.direction_lateral.tolist()
        heading = float(lane.heading)
        if kind is StraightLane:

            def coordinates(x: float, y: float) -> tuple[float, float]:
                return (x - sx) * ux + (y - sy) * uy, (x - sx) * lx + (y - sy) * ly

            def position(s: float, r: float) -> tuple[float, float]:
                return sx + s * ux + r * lx, sy + s * uy + r * ly

            def heading_at(s: float) -> float:
                return heading

        else:
            amplitude, pulsation, phase = float(lane.amplitude), float(lane.pulsation), float(lane.phase)

            def coordinates(x: float, y: float) -> tuple[float, float]:
                s = (x - sx) * ux + (y - sy) * uy
                return s, (x - sx) * lx + (y - sy) * ly - amplitude * math.sin(pulsation * s + phase)

            def position(s: float, r: float) -> tuple[float, float]:
                r = r + amplitude * math.sin(pulsation * s + phase)
                return sx + s * ux + r * lx, sy + s * uy + r * ly

            def heading_at(s: float) -> float:
                return heading + math.atan(amplitude * pulsation * math.cos(pulsation * s + phase))

    elif kind is CircularLane:
        cx, cy = lane.center.tolist()
        start, direction, radius = float(lane.start_phase), float(lane.direction), float(lane.radius)

        def coordinates(x: float, y: float) -> tuple[float, float]:
            dx, dy = x - cx, y - cy
            phi = start + wrap_to_pi(math.atan2(dy, dx) - start)
            return direction * (phi - start) * radius, direction * (radius - math.sqrt(dx * dx + dy * dy))

        def position(s: float, r: float) -> tuple[float, float]:
            phi = direction * s / radius + start
            return cx + (radius - r * direction) * math.cos(phi), cy + (radius - r * direction) * math.sin(phi)

        def heading_at(s: float) -> float:
            return direction * s / radius + start + math.pi / 2 * direction

    else:
        return None
    return FloatLane(coordinates, position, heading_at, float(lane.length), lane.width / 2, float(lane.VEHICLE_LENGTH))


class FloatLaneIndex(RoadNetwork):  # type: ignore[misc]
    """`RoadNetwork` whose closest-lane query runs on `FloatLane`s (built once: a scene's network
    does not change while it is driven)."""

    _float_lanes: list[tuple[Any, FloatLane | None, AbstractLane]] | None = None
    _by_id: dict[int, FloatLane | None] | None = None

    def float_lanes(self) -> list[tuple[Any, FloatLane | None, AbstractLane]]:
        """(index, float form or None, lane) of every lane, in highway-env's order."""
        if self._float_lanes is None:
            self._float_lanes = [
                ((_from, _to, _id), float_lane(lane), lane)
                for _from, to_dict in self.graph.items()
                for _to, lanes in to_dict.items()
                for _id, lane in enumerate(lanes)
            ]
            self._by_id = {id(lane): fl for _, fl, lane in self._float_lanes}
        return self._float_lanes

    def float_of(self, lane: AbstractLane) -> FloatLane | None:
        """`float_lane(lane)` of one of this network's lanes, built once."""
        self.float_lanes()
        assert self._by_id is not None
        return self._by_id[id(lane)] if id(lane) in self._by_id else float_lane(lane)

    def get_closest_lane_index(self, position: Any, heading: float | None = None) -> Any:
        x, y = float(position[0]), float(position[1])
        heading = None if heading is None else float(heading)
        best, best_d = None, math.inf
        for index, fl, lane in self.float_lanes():
            d = fl.distance_with_heading(x, y, heading) if fl else lane.distance_with_heading(position, heading)
            if d < best_d:  # the first of equals, as np.argmin
                best, best_d = index, d
        return best


class FloatNeighbours:
    """Mixin over a highway-env road class: `neighbour_vehicles` on `FloatLane`s."""

    def neighbour_vehicles(self, vehicle: Any, lane_index: Any = None) -> tuple[Any, Any]:
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        network = self.network  # type: ignore[attr-defined]
        as_float = network.float_of if isinstance(network, FloatLaneIndex) else float_lane
        lanes = []
        for lane, offset in search_lanes(self, lane_index):
            fl = as_float(lane)
            if fl is None:
                return super().neighbour_vehicles(vehicle, lane_index)  # type: ignore[misc,no-any-return]
            lanes.append((fl, offset))
        s = lanes[0][0].coordinates(*vehicle.position.tolist())[0]
        s_front = s_rear = None
        v_front = v_rear = None
        for v in self.vehicles + self.objects:  # type: ignore[attr-defined]
            if v is vehicle or isinstance(v, Landmark):
                continue
            x, y = v.position.tolist()
            for fl, offset in lanes:
                s_v, lat_v = fl.coordinates(x, y)
                if not fl.neighbour_on(s_v, lat_v):
                    continue
                s_v += offset
                if s <= s_v and (s_front is None or s_v <= s_front):
                    s_front, v_front = s_v, v
                if s_v < s and (s_rear is None or s_v > s_rear):
                    s_rear, v_rear = s_v, v
                break  # matched on this lane, as highway-env's loop
        return v_front, v_rear


def search_lanes(road: Any, lane_index: Any) -> list[tuple[AbstractLane, float]]:
    """The lanes `Road.neighbour_vehicles` searches, in its order, each with the offset that puts
    its longitudinal coordinate in the first lane's frame."""
    lane = road.network.get_lane(lane_index)
    lanes: list[tuple[AbstractLane, float]] = [(lane, 0)]
    if road.neighbour_vehicles_connected_lanes:
        _from, _to, _id = lane_index
        for next_lanes in road.network.graph.get(_to, {}).values():
            if next_lanes:
                lanes.append((next_lanes[_id] if _id < len(next_lanes) else next_lanes[0], lane.length))
        for to_dict in road.network.graph.values():
            if to_dict.get(_from):
                prev_lanes = to_dict[_from]
                prev_lane = prev_lanes[_id] if _id < len(prev_lanes) else prev_lanes[0]
                lanes.append((prev_lane, -prev_lane.length))
    return lanes


def use_float_queries(road: Any) -> None:
    """Give this one road instance, and its network where it is a plain `RoadNetwork`, the float
    queries (their classes stay untouched)."""
    if type(road.network) is RoadNetwork:
        road.network.__class__ = FloatLaneIndex
    mix_into(road, FloatNeighbours)
