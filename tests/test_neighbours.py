"""The float neighbour search returns what highway-env's own search returns, vehicle for vehicle."""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import numpy as np
import pytest
from highway_env.road.lane import PolyLaneFixedWidth, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from actors.neighbours import FloatNeighbours, projection, use_float_neighbours
from actors.scenarios import load_suite
from actors.simulator import Simulator
from common.config import Config


def searched_lanes(road: Any, vehicle: Any) -> list[Any]:
    """What IDM and MOBIL ask about: the vehicle's lane, its target lane and the lanes beside it."""
    lanes = [None, getattr(vehicle, "target_lane_index", None)]
    lanes += list(road.network.side_lanes(vehicle.lane_index)) if vehicle.lane_index else []
    return list(dict.fromkeys(lanes))


def assert_same_neighbours(road: Any) -> int:
    """Every vehicle's neighbours on every searched lane, both ways; returns how many were compared."""
    compared = 0
    for vehicle in road.vehicles:
        for lane in searched_lanes(road, vehicle):
            want = Road.neighbour_vehicles(road, vehicle, lane)
            got = FloatNeighbours.neighbour_vehicles(road, vehicle, lane)
            assert got[0] is want[0] and got[1] is want[1], (vehicle, lane)
            compared += want[0] is not None or want[1] is not None
    return compared


@pytest.mark.parametrize("traffic", ["replay", "reactive"])
@pytest.mark.parametrize("template", ["intersection", "roundabout", "merge", "highway"])
def test_every_vehicle_finds_the_neighbours_highway_env_finds(
    smoke_cfg: Config, template: str, traffic: Literal["replay", "reactive"]
) -> None:
    sim = Simulator(dataclasses.replace(smoke_cfg.scenario, traffic=traffic))
    suite = load_suite("test")
    sim.reset(next(c for c in map(suite.candidate, range(100)) if c.template == template))
    assert isinstance(sim.env.road, FloatNeighbours)
    compared = 0
    for t in range(80):
        sim.step(1.5 if t < 30 else -1.0, 0.0)  # the ego drives into the traffic, then brakes
        compared += assert_same_neighbours(sim.env.road)
    assert compared > 200  # neighbours were found, not only empty answers compared


def straight_road(positions: list[tuple[float, float]]) -> Road:
    net = RoadNetwork()
    for k in range(2):
        net.add_lane("a", "b", StraightLane([0.0, 4.0 * k], [200.0, 4.0 * k]))
    road = Road(net)
    road.vehicles = [Vehicle(road, np.array(p), 0.0, 10.0) for p in positions]
    use_float_neighbours(road)
    return road


@pytest.mark.parametrize(
    "positions",
    [
        [(50.0, 0.0), (80.0, 0.0), (80.0, 0.0), (20.0, 0.0), (20.0, 0.0)],  # ties ahead and behind
        [(50.0, 0.0), (50.0, 0.0), (50.0, 4.0)],  # side by side, and one level on the next lane
        [(0.0, 0.0), (-4.9, 0.0), (-5.0, 0.0), (204.9, 0.0), (205.0, 0.0)],  # the lane's end margins
        [(50.0, 2.99), (60.0, 3.0), (70.0, -3.0), (80.0, -3.01)],  # the lateral margin
    ],
)
def test_ties_and_margins_are_decided_as_highway_env_decides_them(positions: list[tuple[float, float]]) -> None:
    road = straight_road(positions)
    assert assert_same_neighbours(road) > 0


def test_another_lane_type_falls_back_to_highway_envs_search() -> None:
    lane = PolyLaneFixedWidth([(0.0, 0.0), (50.0, 0.0), (100.0, 10.0)])
    assert projection(lane) is None
    net = RoadNetwork()
    net.add_lane("a", "b", lane)
    road = Road(net)
    road.vehicles = [Vehicle(road, np.array([x, 0.5]), 0.0, 10.0) for x in (10.0, 30.0, 45.0)]
    use_float_neighbours(road)
    assert road.neighbour_vehicles(road.vehicles[1]) == (road.vehicles[2], road.vehicles[0])
    assert assert_same_neighbours(road) == 3
