"""Observation shapes, masks and frames on a hand-built scene (no simulator)."""

from __future__ import annotations

import numpy as np
import pytest
from highway_env.road.lane import StraightLane

from actors.observation import AGENT_FEATURES, MAP_FEATURES, LaneMap, ObservationBuilder, TrajectoryLog
from actors.simulator import AgentStates
from common.config import ObservationConfig

CFG = ObservationConfig(
    num_agents=4, history_steps=3, num_polylines=5, waypoints=4, num_tracked=2, future_steps=3, radius_m=50.0
)


def states(ids: list[int], poses: list[tuple[float, float, float]], speeds: list[float]) -> AgentStates:
    n = len(ids)
    return AgentStates(
        np.array(ids),
        np.array(poses, dtype=float),
        np.array(speeds, dtype=float),
        np.tile([5.0, 2.0], (n, 1)),
    )


@pytest.fixture
def builder() -> ObservationBuilder:
    lane = StraightLane([0.0, 0.0], [0.0, 30.0], speed_limit=15.0)  # heading +y, 30 m
    b = ObservationBuilder(CFG)
    b.reset(LaneMap([(lane, True)], CFG))
    return b


def test_shapes_and_padding(builder: ObservationBuilder) -> None:
    builder.record(states([0, 7], [(0, 0, np.pi / 2), (0, 10, np.pi / 2)], [5, 3]))
    obs = builder.build()
    assert obs["agents"].shape == (4, 3, len(AGENT_FEATURES))
    assert obs["polylines"].shape == (5, 4, len(MAP_FEATURES))
    assert obs["rel_pose"].shape == (9, 9, 3)
    assert obs["agent_ids"].tolist() == [0, 7, -1, -1]
    assert obs["tracked"].tolist() == [1, -1]
    # only the current step exists yet; padding agents are all-zero and masked
    assert obs["agents_mask"].tolist() == [[0, 0, 1], [0, 0, 1], [0, 0, 0], [0, 0, 0]]
    assert not obs["agents"][2:].any()
    assert not obs["rel_pose"][2:4].any() and not obs["rel_pose"][:, 2:4].any()


def test_agent_frames(builder: ObservationBuilder) -> None:
    builder.record(states([0, 7], [(0, 0, np.pi / 2), (0, 10, np.pi / 2)], [5, 3]))
    builder.record(states([0, 7], [(0, 0.5, np.pi / 2), (0, 10.3, np.pi / 2)], [5, 3]))
    obs = builder.build()
    ego = obs["agents"][0]
    # current step: at the origin of its own frame, facing +x, velocity along +x
    np.testing.assert_allclose(ego[-1, :6], [0, 0, 1, 0, 5, 0], atol=1e-6)
    # previous step: 0.5 m behind the current pose
    np.testing.assert_allclose(ego[-2, :2], [-0.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(ego[-1, 6:], [5.0, 2.0])
    # the other agent is 9.8 m straight ahead of the ego, same heading
    np.testing.assert_allclose(obs["rel_pose"][0, 1], [9.8, 0.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(obs["rel_pose"][1, 0], [-9.8, 0.0, 0.0], atol=1e-5)


def test_polylines_in_their_own_frame(builder: ObservationBuilder) -> None:
    builder.record(states([0], [(0, 0, np.pi / 2)], [5]))
    obs = builder.build()
    pl, mask = obs["polylines"], obs["polylines_mask"].astype(bool)
    # 30 m at 1 m spacing in polylines of 4 points sharing end points: 10 polylines, nearest 5 kept
    assert mask.all()
    np.testing.assert_allclose(pl[0, :, 0], [0, 1, 2, 3], atol=1e-6)  # along its own x axis
    np.testing.assert_allclose(pl[..., 1], 0.0, atol=1e-6)
    np.testing.assert_allclose(pl[..., 2], 1.0, atol=1e-6)  # direction = frame axis
    assert (pl[..., 4] == 1.0).all()  # on the ego route
    np.testing.assert_allclose(pl[..., 5], 0.5)  # 15 m/s / 30
    # the nearest polyline starts at the ego: its token pose equals the ego's
    np.testing.assert_allclose(obs["rel_pose"][0, 4], [0.0, 0.0, 0.0], atol=1e-6)


def test_history_keeps_agent_identity_when_order_changes(builder: ObservationBuilder) -> None:
    builder.record(states([0, 3, 4], [(0, 0, 0), (10, 0, 0), (20, 0, 0)], [1, 1, 1]))
    builder.record(states([0, 4, 3], [(0, 0, 0), (5, 0, 0), (11, 0, 0)], [1, 1, 1]))  # 4 overtook 3
    obs = builder.build()
    assert obs["agent_ids"][:3].tolist() == [0, 4, 3]
    # agent 4 moved from x=20 to x=5: its previous position is 15 m ahead of its current one
    np.testing.assert_allclose(obs["agents"][1, -2, :2], [15.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(obs["agents"][2, -2, :2], [-1.0, 0.0], atol=1e-6)


def test_radius_and_capacity_limits(builder: ObservationBuilder) -> None:
    ids = list(range(8))
    poses = [(0.0, 0.0, 0.0)] + [(3.0 * k, 0.0, 0.0) for k in range(1, 7)] + [(500.0, 0.0, 0.0)]
    builder.record(states(ids, poses, [1.0] * 8))
    obs = builder.build()
    assert obs["agent_ids"].tolist() == [0, 1, 2, 3]  # N_a = 4, nearest first
    assert obs["tracked"].tolist() == [1, 2]


def test_futures_in_hindsight() -> None:
    log = TrajectoryLog()
    for t in range(4):
        ids = [0, 5] if t < 3 else [0]  # agent 5 disappears at t = 3
        poses = [(t * 1.0, 0.0, np.pi / 2), (0.0, t * 2.0, 0.0)][: len(ids)]
        log.record(states(ids, poses, [1.0, 2.0][: len(ids)]))
    fut, valid = log.futures(0, np.array([0, 5, -1]), horizon=3)
    # the ego moved +x while facing +y: in its own frame at t=0 that is to its right (-y)
    np.testing.assert_allclose(fut[0], [[0, -1], [0, -2], [0, -3]], atol=1e-9)
    # agent 5 faced +x and moved +y: to its left
    np.testing.assert_allclose(fut[1, :2], [[0, 2], [0, 4]], atol=1e-9)
    assert valid.tolist() == [[True, True, True], [True, True, False], [False, False, False]]
    assert not fut[1, 2].any() and not fut[2].any()
    # the last step has no future at all
    assert not log.futures(3, np.array([0]), 3)[1].any()
