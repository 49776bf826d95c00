"""highway-env's neighbour search in plain floats: the same answer at a fraction of the cost.

`Road.neighbour_vehicles` (every IDM/MOBIL decision calls it, once per vehicle and step and more
for lane changes) projects each other vehicle onto each searched lane with numpy operations on
2-vectors, whose call overhead is most of a busy road's step. `FloatNeighbours` runs the same loop
with the projections written in Python floats. They are the same IEEE operations in the same order
as the lanes' own `local_coordinates` (a 2-vector `np.dot` is its two products summed,
`np.linalg.norm` the root of its squares; `math`'s sin and atan2 are the C library's, as numpy's
scalar ones), so every coordinate, and with it every comparison and tie, is bit-equal. A lane type
other than the templates' straight, sine and circular lanes falls back to highway-env's own
search. `tests/test_neighbours.py` holds the two equal on every vehicle and lane of episodes of
every template in both traffic modes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.vehicle.objects import Landmark

ON_LANE_MARGIN = 1  # highway-env's margin for a neighbour on a lane

Projection = Callable[[float, float], tuple[float, float]]


def projection(lane: AbstractLane) -> Projection | None:
    """(x, y) -> `lane.local_coordinates`, in floats; None for a lane type without one here."""
    kind = type(lane)
    if kind is StraightLane or kind is SineLane:
        sx, sy = lane.start.tolist()
        ux, uy = lane.direction.tolist()
        lx, ly = lane.direction_lateral.tolist()
        if kind is StraightLane:
            return lambda x, y: ((x - sx) * ux + (y - sy) * uy, (x - sx) * lx + (y - sy) * ly)
        amplitude, pulsation, phase = float(lane.amplitude), float(lane.pulsation), float(lane.phase)

        def sine(x: float, y: float) -> tuple[float, float]:
            s = (x - sx) * ux + (y - sy) * uy
            return s, (x - sx) * lx + (y - sy) * ly - amplitude * math.sin(pulsation * s + phase)

        return sine
    if kind is CircularLane:
        cx, cy = lane.center.tolist()
        start, direction, radius = float(lane.start_phase), float(lane.direction), float(lane.radius)

        def circular(x: float, y: float) -> tuple[float, float]:
            dx, dy = x - cx, y - cy
            phi = start + (((math.atan2(dy, dx) - start) + math.pi) % (2 * math.pi) - math.pi)  # utils.wrap_to_pi
            return direction * (phi - start) * radius, direction * (radius - math.sqrt(dx * dx + dy * dy))

        return circular
    return None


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


class FloatNeighbours:
    """Mixin over a highway-env road class: `neighbour_vehicles` with float projections."""

    def neighbour_vehicles(self, vehicle: Any, lane_index: Any = None) -> tuple[Any, Any]:
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lanes = []
        for lane, offset in search_lanes(self, lane_index):
            project = projection(lane)
            if project is None:
                return super().neighbour_vehicles(vehicle, lane_index)  # type: ignore[misc,no-any-return]
            # on_lane with the margin; the three lane types' width is constant
            lanes.append((project, offset, lane.width / 2 + ON_LANE_MARGIN, lane.length, lane.VEHICLE_LENGTH))
        s = lanes[0][0](*vehicle.position.tolist())[0]
        s_front = s_rear = None
        v_front = v_rear = None
        for v in self.vehicles + self.objects:  # type: ignore[attr-defined]
            if v is vehicle or isinstance(v, Landmark):
                continue
            x, y = v.position.tolist()
            for project, offset, half_width, length, margin in lanes:
                s_v, lat_v = project(x, y)
                if not (abs(lat_v) <= half_width and -margin <= s_v < length + margin):
                    continue
                s_v += offset
                if s <= s_v and (s_front is None or s_v <= s_front):
                    s_front, v_front = s_v, v
                if s_v < s and (s_rear is None or s_v > s_rear):
                    s_rear, v_rear = s_v, v
                break  # matched on this lane, as highway-env's loop
        return v_front, v_rear


_FLOAT: dict[type, type] = {}


def use_float_neighbours(road: Any) -> None:
    """Give this one road instance `FloatNeighbours` (its class stays untouched)."""
    if not isinstance(road, FloatNeighbours):
        cls = type(road)
        if cls not in _FLOAT:
            _FLOAT[cls] = type(cls.__name__, (FloatNeighbours, cls), {})
        road.__class__ = _FLOAT[cls]
