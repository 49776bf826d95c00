"""The world's rules the planner assumes beside its predictions (`actors/planner/world_rules.py`):
who follows the ego, a lane that ends, a vehicle that may cut in, and the crossing traffic's time
gap, each on its own and then in the collision risk it changes."""

from __future__ import annotations

import dataclasses

import numpy as np

from actors.geometry import ReferencePath
from actors.planner.costs import EGO_SIZE, collision_risk, prepare_obstacles
from actors.planner.macro_actions import OPTIONS, rollout
from actors.planner.world_rules import OnRoute, followers, merged_at_lane_ends, with_cut_ins, with_time_gaps
from tests.test_planner import CFG, DT, STRAIGHT, moving


def test_only_agents_behind_in_the_egos_lane_and_heading_along_it_follow() -> None:
    pose = np.array(
        [
            [-12.0, 0.3, 0.0],  # behind, in the lane: a follower
            [12.0, 0.0, 0.0],  # ahead
            [-12.0, 4.0, 0.0],  # behind, next lane
            [-12.0, 0.0, np.pi],  # behind, oncoming
        ]
    )
    np.testing.assert_array_equal(
        followers(0.0, 0.0, OnRoute.of(STRAIGHT, pose), np.full(4, 2.0)), [True, False, False, False]
    )


NARROWING = ReferencePath(
    np.array([[0.0, 0.0], [100.0, 0.0], [300.0, 0.0]]),
    np.full(3, 15.0),
    np.array([[-2.0, 6.0], [-2.0, 2.0], [-2.0, 2.0]]),
)


def test_a_vehicle_in_a_lane_that_ends_is_kept_on_the_road() -> None:
    # an agent in the ending lane at l = 4, predicted straight on past the end: moved into the
    # lane that goes on from where the road narrows; one ahead of the narrowing is left alone
    traj = moving(60.0, 4.0, 10.0, 0.0)
    moved = merged_at_lane_ends(NARROWING, traj, OnRoute.of(NARROWING, np.array([[60.0, 4.0, 0.0]])), np.array([2.0]))
    x, y = moved[0, 0, :, 0], moved[0, 0, :, 1]
    assert np.all(y[x < 100.0] == 4.0) and np.allclose(y[x > 100.5], 1.0)
    # on a road that keeps its width (an exit), a prediction that leaves it is not moved
    leaving = moving(60.0, 4.0, 10.0, 1.0)
    np.testing.assert_array_equal(
        merged_at_lane_ends(STRAIGHT, leaving, OnRoute.of(STRAIGHT, np.array([[60.0, 4.0, 0.0]])), np.array([2.0])),
        leaving,
    )


def test_a_vehicle_beside_the_ego_may_cut_in_and_one_behind_or_far_does_not() -> None:
    # beside; behind; two lanes over; beside but stopped (a lane change needs forward motion)
    pose = np.array([[5.0, 4.0, 0.0], [-20.0, 4.0, 0.0], [5.0, 12.0, 0.0], [5.0, -4.0, 0.0]])
    speed = np.array([8.0, 8.0, 8.0, 0.0])
    traj = np.stack([moving(x, y, v, 0.0)[0] for (x, y, _), v in zip(pose, speed, strict=True)])
    out, p = with_cut_ins(
        STRAIGHT,
        0.0,
        0.0,
        traj,
        np.ones((4, 1)),
        OnRoute.of(STRAIGHT, pose),
        speed,
        np.tile([5.0, 2.0], (4, 1)),
        0.2,
        DT,
    )
    assert out.shape == (4, 2, 80, 2)
    np.testing.assert_array_equal(p[:, 1], [0.2, 0.0, 0.0, 0.2])
    np.testing.assert_allclose(out[3, 1], traj[3, 0])  # the stopped one stays where it is
    np.testing.assert_allclose(out[0, 1, 29:, 1], 0.0, atol=1e-9)  # in the ego's lane after 3 s
    np.testing.assert_allclose(out[0, 1, :, 0], 5.0 + 8.0 * DT * np.arange(1, 81))  # at its speed


def test_a_time_gap_adds_each_mode_sooner_and_later_along_its_own_path() -> None:
    t = np.arange(1, 81, dtype=float)
    traj = np.stack([np.stack([10.0 * t * 0.1, np.zeros_like(t)], -1), np.stack([np.zeros_like(t), t], -1)])[:, None]
    probs = np.array([[1.0], [0.4]])
    both = np.ones(2, dtype=bool)
    out, p = with_time_gaps(traj, probs, 5, both)
    assert out.shape == (2, 3, 80, 2) and np.array_equal(p, np.repeat(probs, 3, axis=1))
    assert np.array_equal(out[:, 0], traj[:, 0])
    assert np.array_equal(out[:, 1, :75], traj[:, 0, 5:]) and np.array_equal(
        out[:, 1, 75:], np.repeat(traj[:, 0, -1:], 5, 1)
    )
    assert np.array_equal(out[:, 2, 5:], traj[:, 0, :75]) and np.array_equal(
        out[:, 2, :5], np.repeat(traj[:, 0, :1], 5, 1)
    )
    assert with_time_gaps(traj, probs, 0, both)[0] is traj
    # only agents that cross the route are held to it: the others' copies weigh nothing
    _, p = with_time_gaps(traj, probs, 5, np.array([True, False]))
    assert np.array_equal(p, np.array([[1.0, 1.0, 1.0], [0.4, 0.0, 0.0]]))


def test_a_crossing_gap_that_holds_only_on_the_mean_arrival_is_refused() -> None:
    """The ego drives along x at 8 m/s: an agent crossing its path arrives 1.2 s after the ego has
    passed. No contact on the mode itself; the mode 0.5 s sooner hits."""
    cfg = dataclasses.replace(CFG, time_gap_s=0.5)
    keep = int(np.flatnonzero((OPTIONS == 0.0).all(axis=1))[0])
    seg = rollout(STRAIGHT, 0.0, 0.0, 8.0, OPTIONS[keep : keep + 1], 80, 0.1)
    t = np.arange(1, 81) * 0.1
    crossing_at = float(seg.x[0, 19])  # where the ego is at 2 s
    y = -10.0 * (t - 3.2)  # the agent reaches y = 0 at 3.2 s, moving 10 m/s across the road
    traj = np.stack([np.full_like(t, crossing_at), y], -1)[None, None]
    probs = np.ones((1, 1))
    sizes = np.array([[5.0, 2.0]])
    risk = {}
    for steps in (0, 5):
        tr, p = with_time_gaps(traj, probs, steps, np.ones(1, dtype=bool))
        obs = prepare_obstacles(tr, p, sizes, cfg, np.zeros(2), 200.0, np.array([-np.pi / 2]))
        risk[steps] = float(collision_risk(seg, 0, obs, EGO_SIZE)[0])
    assert risk[0] == 0.0 < risk[5]
