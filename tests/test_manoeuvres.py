"""Manoeuvre onsets from highway-env's lane bookkeeping, and a predictor's reaction latency to them."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from highway_env.road.lane import StraightLane
from highway_env.road.road import RoadNetwork

from actors.episode import PredictionRecord
from actors.manoeuvres import CHECK_AFTER_STEPS, LaneLog, Manoeuvre, latency_summary, reaction, reactions
from common.config import Config

SPEED = 10.0  # m/s, dt = 0.1: a metre a step


def network() -> RoadNetwork:
    """Two parallel lanes a->b (y = 0 and y = 4) and, from b, a choice of two roads (straight on, or up)."""
    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0, 0], [100, 0]))
    net.add_lane("a", "b", StraightLane([0, 4], [100, 4]))
    net.add_lane("b", "c", StraightLane([100, 0], [200, 0]))
    net.add_lane("b", "d", StraightLane([100, 0], [100, 100]))
    return net


def log_of(track: list[tuple[tuple[str, str, int], tuple[str, str, int]]]) -> LaneLog:
    log = LaneLog()
    for lane, target in track:
        log.record([SimpleNamespace(agent_id=7, lane_index=lane, target_lane_index=target)])
    return log


A0, A1, BC, BD = ("a", "b", 0), ("a", "b", 1), ("b", "c", 0), ("b", "d", 0)


def test_a_lane_change_starts_when_its_target_is_set_and_is_done_in_the_target_lane() -> None:
    track = [(A0, A0)] * 5 + [(A0, A1)] * 3 + [(A1, A1)] * 20
    net = network()
    (m,) = log_of(track).manoeuvres(net)
    assert (m.agent, m.kind, m.onset, m.done, m.check) == (7, "lane_change", 5, 8, 8 + CHECK_AFTER_STEPS)
    assert m.lane is net.get_lane(A1)


def test_an_abandoned_lane_change_or_one_without_a_check_step_is_no_manoeuvre() -> None:
    assert log_of([(A0, A0)] * 5 + [(A0, A1)] * 3 + [(A0, A0)] * 20).manoeuvres(network()) == []
    assert log_of([(A0, A0)] * 5 + [(A0, A1)] * 3 + [(A1, A1)] * 5).manoeuvres(network()) == []


def test_a_junction_choice_starts_when_the_route_sets_a_road_among_several() -> None:
    track = [(A0, A0)] * 5 + [(A0, BD)] * 2 + [(BD, BD)] * 60
    net = network()
    (m,) = log_of(track).manoeuvres(net)
    assert (m.kind, m.onset) == ("junction", 5)
    assert m.done == 5 + 40 and m.lane is net.get_lane(BD)  # never left the road: the window's end
    # following a road with one way on is no choice
    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0, 0], [100, 0]))
    net.add_lane("b", "c", StraightLane([100, 0], [200, 0]))
    assert log_of([(A0, A0)] * 5 + [(A0, BC)] * 2 + [(BC, BC)] * 60).manoeuvres(net) == []


def records(steps: int, up_from: int | None, probs: tuple[float, float] = (0.9, 0.1)) -> list[PredictionRecord]:
    """Two modes of agent 7 driving along x at a metre a step: mode 0 stays at y = 0 until step
    `up_from`, when it moves to the upper lane (y = 4); mode 1 always goes up."""
    out = []
    for t in range(steps):
        x = t + 1.0 + np.arange(30)
        keep = np.stack([x, np.zeros(30)], -1)
        up = np.stack([x, np.full(30, 4.0)], -1)
        first = up if up_from is not None and t >= up_from else keep
        world = np.stack([first, up])[None].astype(np.float32)
        out.append(PredictionRecord(np.array([7]), world, world, np.log(np.array([probs], np.float32))))
    return out


@pytest.mark.parametrize(("up_from", "latency"), [(0, 0), (5, 0), (7, 2), (8, 3), (9, None), (None, None)])
def test_the_latency_is_the_steps_from_the_onset_to_the_first_most_likely_mode_in_the_lane(
    up_from: int | None, latency: int | None
) -> None:
    m = Manoeuvre(7, "lane_change", onset=5, done=8, check=18, lane=network().get_lane(A1))
    found = reaction(m, records(20, up_from))
    assert found is not None and found.window == 3 and found.steps == latency
    # a less likely mode that goes up predicts nothing
    assert reaction(m, records(20, None, (0.6, 0.4))).steps is None  # type: ignore[union-attr]


def test_an_agent_not_predicted_in_the_window_is_not_judged_and_misses_count_their_window() -> None:
    m = Manoeuvre(3, "lane_change", onset=5, done=8, check=18, lane=network().get_lane(A1))
    assert reaction(m, records(20, 0)) is None and reactions([m], records(20, 0)) == []
    hit = Manoeuvre(7, "lane_change", 5, 8, 18, network().get_lane(A1))
    summary = latency_summary([reaction(hit, records(20, 7)), reaction(hit, records(20, None))])  # type: ignore[list-item]
    assert summary == {"reaction_events": 2, "reaction_steps": (2 + 4) / 2, "reaction_missed": 0.5}
    assert latency_summary([])["reaction_steps"] is None


def test_in_real_traffic_the_exact_log_reacts_sooner_than_constant_velocity(smoke_cfg: Config) -> None:
    from actors.env import DrivingEnv
    from actors.episode import run_episode
    from actors.policies import make_policy
    from actors.scenarios import Scenario
    from distributed.evaluate import make_predictor

    env = DrivingEnv(smoke_cfg, "test")
    idm = make_policy("idm", smoke_cfg)
    latency, events = {}, {}
    for name in ("log", "cv"):
        found = run_episode(env, idm, Scenario("highway", 900003), make_predictor(name, smoke_cfg, None))
        summary = latency_summary(found.reactions)
        latency[name], events[name] = float(summary["reaction_steps"] or 0), summary["reaction_events"]
    assert events["log"] == events["cv"] != 0  # the same traffic, whatever is predicted of it
    assert latency["log"] < latency["cv"]
