"""How other vehicles perceive the ego: the `replay` traffic of the paper, or highway-env's `reactive`.

The paper replays logged agents (WOMD in MetaDrive) that react to the ego only to avoid rear-ending
it. `replay` gives highway-env the same rule without touching its classes process-wide: the road
of one scenario becomes an instance of a subclass of its own class (`Road` or `RegulatedRoad`)
whose neighbour queries leave the ego out, except where the ego is the querying vehicle's leader in
its own lane (or in the lane it is changing into) and travels along it; whose right-of-way rules
never pair a vehicle with the ego; and whose spawn check (`ego_hidden`) does not see the ego.
Among themselves the vehicles drive exactly as before, so until a vehicle perceives the ego its
trajectory is the scenario's ego-free log.

Every vehicle whose decisions read the ego, or read a vehicle that did (as a neighbour, or as the
other party of a right-of-way test within reach), is marked `ego_influenced`: the log is exact for
every other vehicle, and tests check it on that mark. So is a vehicle that collides with a marked
one. What stays unmarked needs the log to see: a spawn that the log had and an episode's queue
behind the ego blocks (or the reverse), or a collision the log had and the episode avoids.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from actors.mixins import mix_into

LEADER_MAX_HEADING_RAD = np.pi / 4  # an ego crossing a lane at a junction is not that lane's leader


def influenced(vehicle: Any, ego: Any) -> bool:
    return vehicle is ego or bool(getattr(vehicle, "ego_influenced", False))


def _mark(vehicle: Any, ego: Any, *seen: Any) -> None:
    if vehicle is not ego and any(v is not None and influenced(v, ego) for v in seen):
        vehicle.ego_influenced = True


def _leads_in_lane(road: Any, vehicle: Any, lane_index: Any, ego: Any) -> bool:
    """The ego is ahead of `vehicle` in the vehicle's own lane (or the lane it is moving into),
    heading along it."""
    lane_index = lane_index or vehicle.lane_index
    if lane_index not in (vehicle.lane_index, getattr(vehicle, "target_lane_index", None)):
        return False
    lane = road.network.get_lane(lane_index)
    s, _ = lane.local_coordinates(ego.position)
    gap = float(np.angle(np.exp(1j * (ego.heading - lane.heading_at(s)))))
    return abs(gap) < LEADER_MAX_HEADING_RAD


class EgoBlindPerception:
    """Mixin over a highway-env road class: the `replay` perception (see the module docstring)."""

    ego: Any

    def neighbour_vehicles(self, vehicle: Any, lane_index: Any = None) -> tuple[Any, Any]:
        front, rear = super().neighbour_vehicles(vehicle, lane_index)  # type: ignore[misc]
        ego = self.ego
        if vehicle is not ego and (front is ego or rear is ego):
            keep_front = front is ego and _leads_in_lane(self, vehicle, lane_index, ego)
            with ego_hidden(self):
                hidden_front, hidden_rear = super().neighbour_vehicles(vehicle, lane_index)  # type: ignore[misc]
            front = ego if keep_front else hidden_front
            rear = hidden_rear if rear is ego else rear
        _mark(vehicle, ego, front, rear)
        return front, rear

    def step(self, dt: float) -> None:
        """The road's step; a vehicle that collides with an influenced one is influenced too."""
        before = {id(v) for v in self.vehicles if v.crashed}  # type: ignore[attr-defined]
        super().step(dt)  # type: ignore[misc]
        hit = [v for v in self.vehicles if v.crashed and id(v) not in before]  # type: ignore[attr-defined]
        for v in hit:
            near = [u for u in hit if u is not v and np.linalg.norm(u.position - v.position) < 2 * v.LENGTH]
            _mark(v, self.ego, *near)

    def is_conflict_possible(self, v1: Any, v2: Any, horizon: int = 3, step: float = 0.25) -> bool:
        """RegulatedRoad's right-of-way test (a static method there), never against the ego."""
        ego = self.ego
        if v1 is ego or v2 is ego:
            return False
        conflict: bool = super().is_conflict_possible(v1, v2, horizon, step)  # type: ignore[misc]
        # the outcome reads the other's state whenever the two can meet within the horizon, so
        # whether or not a conflict is found (the log may have had one the episode has not)
        reach = (v1.speed + v2.speed) * horizon + v1.LENGTH + v2.LENGTH
        if conflict or np.linalg.norm(v1.position - v2.position) < reach:
            _mark(v1, ego, v2)
            _mark(v2, ego, v1)
        return conflict


def make_ego_blind(road: Any, ego: Any) -> None:
    """Give this one road instance the `replay` perception of `ego` (its class stays untouched)."""
    mix_into(road, EgoBlindPerception, "EgoBlind")
    road.ego = ego


@contextmanager
def ego_hidden(road: Any) -> Iterator[None]:
    """The road's vehicle list without its ego for the duration (restored at the same index); a road
    that `make_ego_blind` did not touch has no ego to hide."""
    vehicles = road.vehicles
    ego = getattr(road, "ego", None)
    index = next((i for i, v in enumerate(vehicles) if v is ego), None)
    if index is None:
        yield
        return
    road.vehicles = vehicles[:index] + vehicles[index + 1 :]
    try:
        yield
    finally:
        # the body may rebuild or extend the list (spawns append): put the ego back where it was
        rest = road.vehicles
        road.vehicles = rest[:index] + [ego] + rest[index:]
