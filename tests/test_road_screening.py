"""The screened pairwise tests answer what highway-env's own tests answer, pair for pair, and an
episode drives exactly as it does without the screen."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import pytest
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.objects import RoadObject

from actors import road_screening
from actors.road_screening import ScreenedCollisions, ScreenedRoad, route_positions
from actors.simulator import Simulator
from common.config import Config
from tests.test_road_queries import TEMPLATES, drive, scene


def pairs(road: Any) -> list[tuple[Any, Any]]:
    return [(v, o) for i, v in enumerate(road.vehicles) for o in road.vehicles[i + 1 :] + road.objects]


@pytest.mark.parametrize("traffic", ["replay", "reactive"])
@pytest.mark.parametrize("template", TEMPLATES)
def test_a_cleared_pair_is_one_highway_envs_collision_precheck_clears(
    smoke_cfg: Config, template: str, traffic: Literal["replay", "reactive"]
) -> None:
    sim = scene(smoke_cfg, template, traffic)
    dt = sim.cfg.dt
    cleared = kept = 0
    for _ in drive(sim, 80):
        for v, o in pairs(sim.env.road):
            if ScreenedCollisions.clears(v, o, dt):
                assert np.linalg.norm(o.position - v.position) > (v.diagonal + o.diagonal) / 2 + v.speed * dt
                assert not any(RoadObject._is_colliding(v, o, dt)[:2])
                cleared += 1
            else:
                kept += 1
    assert cleared > 5 * kept > 0  # the screen clears most pairs, and some reach highway-env's test


@pytest.mark.parametrize("traffic", ["replay", "reactive"])
def test_the_right_of_way_test_answers_highway_envs_answer_for_every_pair(
    smoke_cfg: Config, traffic: Literal["replay", "reactive"]
) -> None:
    sim = scene(smoke_cfg, "intersection", traffic)
    road = sim.env.road
    assert isinstance(road, RegulatedRoad) and ScreenedRoad in type(road).__mro__
    times = np.arange(0.25, 3, 0.25)
    conflicts = screened = 0
    for _ in drive(sim, 80):
        vehicles = [v for v in road.vehicles if isinstance(v, ControlledVehicle)]
        for v in vehicles:  # the float routes are highway-env's, to far under the screen's margin
            want = np.array(v.predict_trajectory_constant_speed(times)[0])
            got = route_positions(road.network, v, times.tolist())
            assert got is not None and np.abs(np.array(got) - want).max() < 1e-9
        road._routes = {}  # as during an enforcement
        try:
            for i, v1 in enumerate(vehicles):
                for v2 in vehicles[i + 1 :]:
                    want_conflict = bool(RegulatedRoad.is_conflict_possible(v1, v2))  # None for no
                    assert ScreenedRoad.is_conflict_possible(road, v1, v2) == want_conflict
                    conflicts += want_conflict
                    screened += road_screening.far_apart(road._route(v1, 3, 0.25), road._route(v2, 3, 0.25), v1.LENGTH)
        finally:
            road._routes = None
    assert conflicts > 0 and screened > 10 * conflicts


@pytest.mark.parametrize("template", TEMPLATES)
def test_an_episode_drives_exactly_as_without_the_screen(
    smoke_cfg: Config, template: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    def states(sim: Simulator) -> list[np.ndarray]:
        return [sim.states().pose.copy() for _ in drive(sim, 60)]

    screened = states(scene(smoke_cfg, template, "replay"))
    monkeypatch.setattr(road_screening, "far_apart", lambda *_: False)
    monkeypatch.setattr(ScreenedCollisions, "clears", lambda *_: False)
    plain = states(scene(smoke_cfg, template, "replay"))
    assert len(screened) == len(plain) == 60
    for a, b in zip(screened, plain, strict=True):
        assert np.array_equal(a, b)
