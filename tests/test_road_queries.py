"""The float road queries answer what highway-env's own answer, vehicle for vehicle and lane for lane."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any, Literal

import numpy as np
import pytest
from highway_env.road.lane import PolyLaneFixedWidth, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from actors.road_queries import FloatLaneIndex, FloatNeighbours, float_lane, use_float_queries
from actors.scenarios import load_suite
from actors.simulator import Simulator
from common.config import Config

TEMPLATES = ["intersection", "roundabout", "merge", "highway"]


def searched_lanes(road: Any, vehicle: Any) -> list[Any]:
    """What IDM and MOBIL ask about: the vehicle's lane, its target lane and the lanes beside it."""
    lanes = [None, getattr(vehicle, "target_lane_index", None)]
    lanes += list(road.network.side_lanes(vehicle.lane_index)) if vehicle.lane_index else []
    return list(dict.fromkeys(lanes))


def assert_same_neighbours(road: Any) -> int:
    """Every vehicle's neighbours on every searched lane, both ways; returns how many answers held one."""
    found = 0
    for vehicle in road.vehicles:
        for lane in searched_lanes(road, vehicle):
            want = Road.neighbour_vehicles(road, vehicle, lane)
            got = FloatNeighbours.neighbour_vehicles(road, vehicle, lane)
            assert got[0] is want[0] and got[1] is want[1], (vehicle, lane)
            found += want[0] is not None or want[1] is not None
    return found


def assert_same_lane(network: Any, position: Any, heading: Any) -> None:
    for h in (heading, None):
        want = RoadNetwork.get_closest_lane_index(network, position, h)
        assert FloatLaneIndex.get_closest_lane_index(network, position, h) == want, (position, h)


def scene(cfg: Config, template: str, traffic: Literal["replay", "reactive"] = "replay") -> Simulator:
    sim = Simulator(dataclasses.replace(cfg.scenario, traffic=traffic))
    suite = load_suite("test")
    sim.reset(next(c for c in map(suite.candidate, range(100)) if c.template == template))
    return sim


def drive(sim: Simulator, steps: int) -> Iterator[int]:
    """The ego drives into the traffic, then brakes; yields after every step."""
    for t in range(steps):
        sim.step(1.5 if t < 30 else -1.0, 0.0)
        yield t


@pytest.mark.parametrize("traffic", ["replay", "reactive"])
@pytest.mark.parametrize("template", TEMPLATES)
def test_every_vehicle_finds_the_lane_and_neighbours_highway_env_finds(
    smoke_cfg: Config, template: str, traffic: Literal["replay", "reactive"]
) -> None:
    sim = scene(smoke_cfg, template, traffic)
    road = sim.env.road
    assert FloatNeighbours in type(road).__mro__ and type(road.network) is FloatLaneIndex
    found = 0
    for _ in drive(sim, 80):
        found += assert_same_neighbours(road)
        for vehicle in road.vehicles:
            assert_same_lane(road.network, vehicle.position, vehicle.heading)
    assert found > 200  # neighbours were found, not only empty answers compared


@pytest.mark.parametrize("template", TEMPLATES)
def test_any_pose_gets_the_lane_highway_env_gives_it(smoke_cfg: Config, template: str) -> None:
    """Poses all over the scene, on lanes, between them, off the ends, any heading."""
    network = scene(smoke_cfg, template).env.road.network
    points = np.array([lane.position(s, 0.0) for _, _, lane in network.float_lanes() for s in (0.0, lane.length)])
    rng = np.random.default_rng(0)
    low, high = points.min(0) - 20.0, points.max(0) + 20.0
    for _ in range(300):
        assert_same_lane(network, rng.uniform(low, high), float(rng.uniform(-2 * np.pi, 2 * np.pi)))


def straight_road(positions: list[tuple[float, float]]) -> Road:
    net = RoadNetwork()
    for k in range(2):
        net.add_lane("a", "b", StraightLane([0.0, 4.0 * k], [200.0, 4.0 * k]))
    road = Road(net)
    road.vehicles = [Vehicle(road, np.array(p), 0.0, 10.0) for p in positions]
    use_float_queries(road)
    return road


@pytest.mark.parametrize(
    "positions",
    [
        [(50.0, 0.0), (80.0, 0.0), (80.0, 0.0), (20.0, 0.0), (20.0, 0.0)],  # ties ahead and behind
        [(50.0, 0.0), (50.0, 0.0), (50.0, 4.0)],  # side by side, and one level on the next lane
        [(0.0, 0.0), (-4.9, 0.0), (-5.0, 0.0), (204.9, 0.0), (205.0, 0.0)],  # the lane's end margins
        [(50.0, 2.99), (60.0, 3.0), (70.0, -3.0), (80.0, -3.01)],  # the lateral margin
        [(50.0, 2.0), (60.0, 2.0), (70.0, 2.0)],  # halfway between the lanes: a tie for the lane
    ],
)
def test_ties_and_margins_are_decided_as_highway_env_decides_them(positions: list[tuple[float, float]]) -> None:
    road = straight_road(positions)
    assert assert_same_neighbours(road) > 0
    for vehicle in road.vehicles:
        assert_same_lane(road.network, vehicle.position, vehicle.heading)


def test_another_lane_type_falls_back_to_highway_envs_code() -> None:
    lane = PolyLaneFixedWidth([(0.0, 0.0), (50.0, 0.0), (100.0, 10.0)])
    assert float_lane(lane) is None
    net = RoadNetwork()
    net.add_lane("a", "b", lane)
    net.add_lane("a", "b", StraightLane([0.0, 8.0], [100.0, 8.0]))
    road = Road(net)
    road.vehicles = [Vehicle(road, np.array([x, 0.5]), 0.0, 10.0) for x in (10.0, 30.0, 45.0)]
    use_float_queries(road)
    assert road.neighbour_vehicles(road.vehicles[1]) == (road.vehicles[2], road.vehicles[0])
    assert assert_same_neighbours(road) == 3
    for vehicle in road.vehicles:
        assert vehicle.lane_index == ("a", "b", 0)
        assert_same_lane(net, vehicle.position, vehicle.heading)
