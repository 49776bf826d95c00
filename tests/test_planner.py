"""The macro-action MCTS planner: rollouts, costs, overlap guarantee, search behaviour, reference equality."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from actors.geometry import ReferencePath
from actors.planner.agent import brakes, first_node_risk
from actors.planner.costs import (
    CIRCLES,
    circle_centres,
    circle_geometry,
    collision_risk,
    mode_weights,
    prepare_obstacles,
)
from actors.planner.macro_actions import NUM_OPTIONS, OPTIONS, option_trajectory, plan_trajectory, rollout
from actors.planner.mcts import MCTS, EgoState
from actors.vehicles import frenet_step
from common.config import PlannerConfig
from tests.planner_reference import fanned_trajectories, reference_plan

CFG = PlannerConfig(prior="uniform")
DT = 0.1
STRAIGHT = ReferencePath(np.array([[0.0, 0.0], [1000.0, 0.0]]), np.array([15.0, 15.0]), np.array([[-6.0, 6.0]] * 2))


def test_the_eleven_options() -> None:
    assert NUM_OPTIONS == 11
    pairs = {tuple(o) for o in OPTIONS}
    expected = {(a, 0.0) for a in (-4, -2, 0, 1, 3)} | {(a, v) for a in (-2, 0, 1) for v in (-1, 1)}
    assert pairs == expected


def test_rollout_matches_the_simulated_ego_step_by_step() -> None:
    k = NUM_OPTIONS
    seg = rollout(STRAIGHT, np.full(k, 10.0), np.full(k, 0.5), np.full(k, 3.0), OPTIONS, 40, DT)
    for j, (a, v_l) in enumerate(OPTIONS):
        s, v = 10.0, 3.0
        for t in range(40):
            s, v, _ = frenet_step(s, v, a, DT)
            assert seg.s[j, t] == pytest.approx(s, abs=1e-9)
            assert seg.v[j, t] == pytest.approx(v, abs=1e-9)
        assert seg.l[j, -1] == pytest.approx(0.5 + v_l * 4.0)
    assert (seg.v >= 0).all()
    assert (np.diff(seg.s, axis=1) >= -1e-12).all()  # never reverses


@pytest.mark.parametrize("length", [1, 5, 10, 20, 40])
def test_every_paper_option_length_plans(length: int) -> None:
    cfg = dataclasses.replace(CFG, option_length=length, iterations=30)
    result = MCTS(cfg, DT).plan(
        STRAIGHT, EgoState(0.0, 0.0, 8.0, 0.0), prepare_obstacles(*_no_agents(80), cfg, np.zeros(2), 100.0, np.zeros(0))
    )
    assert 0 <= result.option < NUM_OPTIONS and result.iterations == 30
    assert len(result.sequence) <= 80 // length
    assert result.ego_plan.shape == (length, 3)


def _no_agents(t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros((0, 6, t, 2)), np.zeros((0, 6)), np.zeros((0, 2))


# ---- overlap: the covering circles never miss an overlap of the true rectangles -----------------


def _corners(x: float, y: float, h: float, length: float, width: float) -> np.ndarray:
    c, s = np.cos(h), np.sin(h)
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2, width / 2]
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def _rectangles_overlap(a: np.ndarray, b: np.ndarray, touch: float = 1e-9) -> bool:
    """Separating axis theorem on two convex quadrilaterals; rectangles that only touch (overlap
    depth under `touch` along some axis, e.g. corner to corner) do not overlap."""
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() + touch or pb.max() < pa.min() + touch:
                return False
    return True


def _circles_overlap(p: tuple[float, ...], q: tuple[float, ...]) -> bool:
    (x1, y1, h1, l1, w1), (x2, y2, h2, l2, w2) = p, q
    o1, r1 = circle_geometry(np.array(l1), np.array(w1))
    o2, r2 = circle_geometry(np.array(l2), np.array(w2))
    c1 = circle_centres(np.array(x1), np.array(y1), np.array(h1), o1)
    c2 = circle_centres(np.array(x2), np.array(y2), np.array(h2), o2)
    d = np.linalg.norm(c1[:, None, :] - c2[None, :, :], axis=-1)
    return bool((d < r1 + r2).any())


pose = st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(-np.pi, np.pi), st.floats(2.0, 7.0), st.floats(1.0, 3.0))


@settings(max_examples=400, deadline=None)
@given(pose, pose)
@example((0.0, 0.0, 0.0, 2.0, 1.0), (2.0, 1.0, 0.0, 2.0, 1.0))  # corners touching: no overlap
def test_circles_never_miss_a_rectangle_overlap(p: tuple[float, ...], q: tuple[float, ...]) -> None:
    if _rectangles_overlap(_corners(*p), _corners(*q)):
        assert _circles_overlap(p, q)


def test_circles_cover_the_rectangle() -> None:
    offsets, radius = circle_geometry(np.array(5.0), np.array(2.0))
    assert len(offsets) == CIRCLES
    corners = _corners(0, 0, 0, 5.0, 2.0)
    centres = circle_centres(np.array(0.0), np.array(0.0), np.array(0.0), offsets)
    for c in corners:
        assert (np.linalg.norm(centres - c, axis=1) <= radius + 1e-9).any()


# ---- probability threshold -----------------------------------------------------------------------


def test_p_threshold_filters_modes() -> None:
    probs = np.array([[0.5, 0.4, 0.1], [0.2, 0.2, 0.6]])
    np.testing.assert_allclose(
        mode_weights(probs, dataclasses.replace(CFG, p_threshold=0.15)), [[0.5, 0.4, 0], [0.2, 0.2, 0.6]]
    )
    np.testing.assert_allclose(mode_weights(probs, dataclasses.replace(CFG, p_threshold=0.0)), probs)
    ml = mode_weights(probs, dataclasses.replace(CFG, most_likely_only=True))
    np.testing.assert_allclose(ml, [[0.5, 0, 0], [0, 0, 0.6]])
    tie = mode_weights(np.array([[0.5, 0.5]]), dataclasses.replace(CFG, most_likely_only=True))
    assert (tie > 0).sum() == 1


def test_only_kept_modes_add_risk() -> None:
    # mode 0 (p = 0.9) stays far away; mode 1 (p = 0.1) parks on the ego's path
    t = 20
    traj = np.zeros((1, 2, t, 2))
    traj[0, 0, :, 1] = 50.0
    traj[0, 1, :, 0] = 8.0
    probs = np.array([[0.9, 0.1]])
    seg = rollout(STRAIGHT, np.zeros(1), np.zeros(1), np.full(1, 5.0), OPTIONS[5:6], t, DT)
    risks = {}
    for p_th in (0.0, 0.15):
        cfg = dataclasses.replace(CFG, p_threshold=p_th)
        obs = prepare_obstacles(traj, probs, np.array([[5.0, 2.0]]), cfg, np.zeros(2), 100.0, np.zeros(1))
        risks[p_th] = float(collision_risk(seg, 0, obs, (5.0, 2.0))[0])
    assert risks[0.15] == 0.0
    assert 0.0 < risks[0.0] <= 0.1


# ---- search behaviour ----------------------------------------------------------------------------


def _static_obstacle(x: float, t: int = 80) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    traj = np.zeros((1, 1, t, 2))
    traj[..., 0] = x
    return traj, np.ones((1, 1)), np.array([[5.0, 2.0]])


SINGLE_LANE = ReferencePath(np.array([[0.0, 0.0], [1000.0, 0.0]]), np.array([15.0, 15.0]), np.array([[-2.0, 2.0]] * 2))


def test_a_certain_collision_ahead_makes_it_brake() -> None:
    traj, probs, sizes = _static_obstacle(30.0)
    obs = prepare_obstacles(traj, probs, sizes, CFG, np.zeros(2), 200.0, np.zeros(1))
    result = MCTS(CFG, DT).plan(SINGLE_LANE, EgoState(0.0, 0.0, 12.0, 0.0), obs)
    assert OPTIONS[result.option][0] < 0
    # and on a wide road it may swerve instead, but it never keeps its speed straight into it
    wide = MCTS(CFG, DT).plan(STRAIGHT, EgoState(0.0, 0.0, 12.0, 0.0), obs)
    a, v_l = OPTIONS[wide.option]
    assert a < 0 or v_l != 0


def test_a_free_road_approaches_the_speed_limit() -> None:
    planner = MCTS(CFG, DT)
    s, l, v, a = 0.0, 0.0, 4.0, 0.0
    obs = prepare_obstacles(*_no_agents(80), CFG, np.zeros(2), 100.0, np.zeros(0))
    first = None
    for _ in range(120):
        option = planner.plan(STRAIGHT, EgoState(s, l, v, a), obs).option
        a, v_l = OPTIONS[option]
        first = first if first is not None else a
        s, v, _ = frenet_step(s, v, a, DT)
        l += v_l * DT
    assert first is not None and first > 0
    assert v == pytest.approx(15.0, abs=2.0)
    assert abs(l) < 1.0


def test_the_dqn_prior_is_eq_9_at_temperature_one_and_flattens_above() -> None:
    from actors.planner.agent import entropy, q_prior

    q = np.array([3.0, 1.0, -2.0, 0.5])
    assert q_prior(q) == pytest.approx(np.exp(q) / np.exp(q).sum())
    assert q_prior(q, 2.0) == pytest.approx(np.exp(q / 2) / np.exp(q / 2).sum())
    h = [entropy(q_prior(q, t)) for t in (0.1, 1.0, 10.0, 1e6)]
    assert h == sorted(h) and h[-1] == pytest.approx(np.log(4)) and h[0] < 1e-6
    assert q_prior(np.array([1e4, 0.0]), 1e-3)[0] == 1.0  # no overflow however sharp


def test_the_prior_shifts_visit_counts() -> None:
    obs = prepare_obstacles(*_no_agents(80), CFG, np.zeros(2), 100.0, np.zeros(0))
    ego = EgoState(0.0, 0.0, 10.0, 0.0)
    uniform = MCTS(CFG, DT).plan(STRAIGHT, ego, obs)
    favour = 2  # (-2, 0): a plausible but not the best option on a free road
    prior = np.full(NUM_OPTIONS, 0.02)
    prior[favour] = 1 - 0.02 * (NUM_OPTIONS - 1)
    biased = MCTS(CFG, DT).plan(STRAIGHT, ego, obs, prior)
    assert biased.visits[favour] > uniform.visits[favour]
    assert biased.visits.sum() == uniform.visits.sum() == CFG.iterations


def test_an_exhausted_time_budget_stops_early() -> None:
    cfg = dataclasses.replace(CFG, iterations=10_000, time_budget_ms=5.0)
    cfg = dataclasses.replace(cfg)
    obs = prepare_obstacles(*_no_agents(80), cfg, np.zeros(2), 100.0, np.zeros(0))
    result = MCTS(cfg, DT).plan(STRAIGHT, EgoState(0.0, 0.0, 10.0, 0.0), obs)
    assert 1 <= result.iterations < 10_000


def random_scene(seed: int, agents: int = 4, modes: int = 3, t: int = 80) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    start = rng.uniform([-10, -8], [40, 8], size=(agents, 2))
    heading = rng.uniform(-np.pi, np.pi, agents)
    speed = rng.uniform(0, 8, (agents, modes))
    turn = rng.uniform(-0.3, 0.3, (agents, modes))
    traj = fanned_trajectories(start, heading, speed, turn, t, DT)
    probs = rng.dirichlet(np.ones(modes), size=agents)
    return traj, probs, np.tile([5.0, 2.0], (agents, 1)), heading


@pytest.mark.parametrize("beyond", [True, False], ids=["full-horizon-absorbing", "paper"])
@pytest.mark.parametrize("seed", range(6))
def test_vectorized_search_equals_the_plain_python_reference(seed: int, beyond: bool) -> None:
    cfg = dataclasses.replace(CFG, iterations=40, p_threshold=0.0, full_horizon=beyond, collision_ends=beyond)
    traj, probs, sizes, heading = random_scene(seed)
    obs = prepare_obstacles(traj, probs, sizes, cfg, np.zeros(2), 200.0, heading)
    ego = EgoState(0.0, 0.2, 6.0, 0.5)
    fast = MCTS(cfg, DT).plan(STRAIGHT, ego, obs)
    option, visits = reference_plan(STRAIGHT, ego, obs, cfg, DT)
    assert fast.option == option
    np.testing.assert_array_equal(fast.visits, visits)


# ---- safety beyond the paper: followers, cut-ins, the braking fallback, the full horizon ---------


def moving(x0: float, y0: float, vx: float, vy: float, t: int = 80) -> np.ndarray:
    """(1, 1, t, 2): one agent, one mode, at constant velocity."""
    time = DT * np.arange(1, t + 1)
    return np.stack([x0 + vx * time, y0 + vy * time], -1)[None, None]


def _plan(traj: np.ndarray, follows: np.ndarray | None, cfg: PlannerConfig = CFG, road: ReferencePath = SINGLE_LANE):
    obs = prepare_obstacles(
        traj,
        np.ones((len(traj), 1)),
        np.tile([5.0, 2.0], (len(traj), 1)),
        cfg,
        np.zeros(2),
        200.0,
        np.zeros(len(traj)),
        follows,
    )
    return MCTS(cfg, DT).plan(road, EgoState(0.0, 0.0, 10.0, 0.0), obs)


def test_a_follower_predicted_through_the_ego_is_not_fled() -> None:
    # a vehicle 12 m behind in the ego's lane, predicted at 16 m/s straight through it: the
    # follower keeps its distance, so the ego plans as on a free road instead of fleeing
    phantom = moving(-12.0, 0.0, 16.0, 0.0)
    free = _plan(np.zeros((0, 1, 80, 2)), None)
    kept = _plan(phantom, np.array([True]))
    fled = _plan(phantom, np.array([False]))
    assert kept.option == free.option
    assert fled.option != free.option  # without the rule the phantom decides the plan


def test_a_cut_in_ahead_is_not_driven_into() -> None:
    # a slower vehicle in the next lane, 8 m ahead, moving into the ego's lane at 1.5 m/s
    cut_in = moving(8.0, -3.5, 6.0, 1.5)
    result = _plan(cut_in, np.array([False]), road=STRAIGHT)
    a, v_l = OPTIONS[result.option]
    assert a < 0 or v_l > 0  # brakes, or moves away from it


def test_the_braking_fallback_brakes_only_when_every_option_collides() -> None:
    cfg = CFG
    ego = EgoState(0.0, 0.0, 12.0, 0.0)
    sizes = np.array([[5.0, 2.0]])
    close = prepare_obstacles(*_static_obstacle(18.0)[:2], sizes, cfg, np.zeros(2), 200.0, np.zeros(1))
    risk = first_node_risk(SINGLE_LANE, ego, close, cfg, DT)
    assert risk[:-1].min() > 0 and brakes(risk, cfg)
    assert not brakes(risk, dataclasses.replace(cfg, emergency_brake=0.0))
    far = prepare_obstacles(*_static_obstacle(60.0)[:2], sizes, cfg, np.zeros(2), 200.0, np.zeros(1))
    assert not brakes(first_node_risk(SINGLE_LANE, ego, far, cfg, DT), cfg)


@pytest.mark.parametrize("full_horizon", [True, False], ids=["full-horizon", "paper"])
def test_a_stopped_vehicle_ahead_is_braked_for_in_time(full_horizon: bool) -> None:
    # 30 m ahead at 12 m/s: the first node of holding on is still free, the horizon is not
    cfg = dataclasses.replace(CFG, full_horizon=full_horizon)
    traj, probs, sizes = _static_obstacle(30.0)
    obs = prepare_obstacles(traj, probs, sizes, cfg, np.zeros(2), 200.0, np.zeros(1))
    result = MCTS(cfg, DT).plan(SINGLE_LANE, EgoState(0.0, 0.0, 12.0, 0.0), obs)
    assert OPTIONS[result.option][0] < 0


# a road of two lanes (l in [-2, 6]) that narrows to one (l in [-2, 2]) at s = 100


def test_a_plan_is_its_options_rolled_out_one_after_another() -> None:
    ego = (10.0, 0.5, 8.0)
    t_o, dt = 20, 0.1
    plan = plan_trajectory(STRAIGHT, *ego, [3, 9, 0], t_o, dt)
    assert plan.shape == (3 * t_o, 3)
    assert np.array_equal(plan[:t_o], option_trajectory(STRAIGHT, *ego, 3, t_o, dt))
    seg = rollout(STRAIGHT, *ego, OPTIONS[3:4], t_o, dt)
    after = (float(seg.s[0, -1]), float(seg.l[0, -1]), float(seg.v[0, -1]))
    assert np.array_equal(plan[t_o : 2 * t_o], option_trajectory(STRAIGHT, *after, 9, t_o, dt))
    assert not np.array_equal(plan[t_o : 2 * t_o], plan[:t_o])
