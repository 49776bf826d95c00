"""The gymnasium environment on real highway-env."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from typing import Any

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from highway_env.vehicle.objects import Obstacle

from actors.env import DrivingEnv
from actors.episode import run_episode
from actors.expert import ExpertCache
from actors.policies import ConstantPolicy, ExpertPolicy, IDMPolicy
from actors.scenarios import Scenario
from actors.vehicles import IntentionVehicle
from common.config import Config
from tests.conftest import ROOT

SCENARIOS = [
    Scenario("intersection", 900000),
    Scenario("roundabout", 900006),
    Scenario("merge", 900005),
    Scenario("highway", 900003),
]


def episode_digest(env: DrivingEnv, scenario: Scenario) -> str:
    """Hash of every observation array and reward of one IDM episode."""
    h = hashlib.sha256()
    policy = IDMPolicy()
    obs, info = env.reset(options={"scenario": scenario})
    policy.reset(env)
    done = False
    while not done:
        for k in sorted(obs):
            h.update(np.ascontiguousarray(obs[k]).tobytes())
        obs, r, term, trunc, info = env.step(policy.select_action(obs, info))
        h.update(np.float64(r).tobytes())
        done = term or trunc
    return h.hexdigest()


def test_gymnasium_env_checker(smoke_cfg: Config) -> None:
    env = DrivingEnv(smoke_cfg, "test")
    check_env(env, skip_render_check=True)


@pytest.mark.parametrize("scenario", SCENARIOS, ids=str)
def test_same_seed_gives_a_bit_identical_episode(smoke_cfg: Config, scenario: Scenario) -> None:
    a = DrivingEnv(smoke_cfg, "test")
    first = episode_digest(a, scenario)
    episode_digest(a, Scenario("intersection", 900001))  # something else in between
    assert episode_digest(a, scenario) == first
    assert episode_digest(DrivingEnv(smoke_cfg, "test"), scenario) == first


def test_reward_is_the_design_formula(smoke_cfg: Config) -> None:
    env = DrivingEnv(smoke_cfg, "test")
    env.reset(options={"scenario": SCENARIOS[3]})
    s0 = env.sim.ego.s
    _, r, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert info["r_prog"] == pytest.approx(env.sim.ego.s - s0)
    assert info["r_expert"] == pytest.approx(float(np.linalg.norm(env.sim.ego.position - info["expert_state"][:2])))
    assert r == pytest.approx(info["r_col"] + info["r_prog"] - 0.01 * info["r_expert"])


def test_a_collision_terminates_with_r_col(smoke_cfg: Config) -> None:
    env = DrivingEnv(smoke_cfg, "test")
    env.reset(options={"scenario": SCENARIOS[3]})
    ego = env.sim.ego
    env.sim.env.road.objects.append(Obstacle(env.sim.env.road, env.sim.path.position(ego.s + 12.0, 0.0)))
    for _ in range(20):
        _, r, terminated, truncated, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["reason"] == "collision"
    assert info["r_col"] == -10.0
    assert r == pytest.approx(-10.0 + info["r_prog"] - 0.01 * info["r_expert"])
    failure = env.failure(info["reason"])  # an object ahead: a rear-end, with no vehicle id
    assert failure is not None and failure.kind == "rear_end" and failure.other is None


def test_a_foreseen_contact_crashes_the_ego_as_it_crashes_any_vehicle(smoke_cfg: Config) -> None:
    # highway-env pushes both vehicles of a contact it foresees apart and crashes them on their
    # next step; the ego must not drive on while the other vehicle is pushed clear of it
    env = DrivingEnv(smoke_cfg, "test")
    env.reset(options={"scenario": SCENARIOS[3]})
    env.sim.ego.impact = np.array([0.0, 0.1])
    _, _, terminated, _, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
    assert terminated and info["reason"] == "collision"


def test_driving_off_the_road_terminates(smoke_cfg: Config) -> None:
    env = DrivingEnv(smoke_cfg, "test")
    env.reset(options={"scenario": SCENARIOS[1]})
    for _ in range(60):
        _, _, terminated, truncated, info = env.step(np.array([0.0, 2.0], dtype=np.float32))
        if terminated or truncated:
            break
    assert info["reason"] in ("offroad", "collision")
    failure = env.failure(info["reason"])
    assert failure is not None
    if info["reason"] == "offroad":  # beside a lane that goes on: not a lane end
        assert failure.kind == "offroad"


def test_the_expert_policy_replays_the_cached_expert(smoke_cfg: Config) -> None:
    env = DrivingEnv(smoke_cfg, "test")
    result = run_episode(env, ExpertPolicy(), SCENARIOS[0])
    expert = env.experts.get(SCENARIOS[0])
    assert result.reason == expert.reason and result.steps == expert.steps
    assert result.log_divergence < 1e-6


def test_hindsight_futures_arrive_with_the_last_step(smoke_cfg: Config) -> None:
    env = DrivingEnv(smoke_cfg, "test")
    obs, info = env.reset(options={"scenario": SCENARIOS[0]})
    assert "hindsight" not in info
    steps, done, seen = 0, False, [obs]
    while not done:
        obs, _, term, trunc, info = env.step(np.array([0.5, 0.0], dtype=np.float32))
        steps += 1
        done = term or trunc
        seen.append(obs)
    h = info["hindsight"]
    # each step's lanes, from the episode's distinct polylines, are the polylines its observation
    # held: in each polyline's own frame (its first waypoint), the observation's points and headings
    o = smoke_cfg.observation
    assert h["lane_index"].shape == (steps + 1, o.num_polylines) and h["lanes"].shape[1:] == (o.waypoints, 3)
    assert len(np.unique(h["lane_index"][h["lane_index"] >= 0])) == len(h["lanes"])  # each one used
    for t in (0, steps // 2, steps):
        slots = h["lane_index"][t]
        assert (slots >= 0).sum() == seen[t]["polylines_mask"].any(-1).sum() > 0
        table, valid = h["lanes"][slots[slots >= 0]], h["lanes_valid"][slots[slots >= 0]]
        np.testing.assert_array_equal(valid, seen[t]["polylines_mask"][: len(table)].astype(bool))
        origin = table[:, :1].astype(np.float64)
        c, s = np.cos(origin[..., 2]), np.sin(origin[..., 2])
        dx, dy = table[..., 0] - origin[..., 0], table[..., 1] - origin[..., 1]
        local = np.stack([c * dx + s * dy, -s * dx + c * dy, np.cos(table[..., 2] - origin[..., 2])], -1)
        feats = seen[t]["polylines"][: len(table), :, [0, 1, 2]]  # x, y, cos(heading) in that frame
        np.testing.assert_allclose(np.where(valid[..., None], local, 0), feats, atol=2e-3)
    n, tf = smoke_cfg.observation.num_tracked, smoke_cfg.observation.future_steps
    assert h["futures"].shape == (steps + 1, n, tf, 2) and h["valid"].shape == (steps + 1, n, tf)
    assert not h["valid"][-1].any()  # nothing is known after the last step
    assert h["valid"][0].any()
    # padding slots never have futures
    assert not h["valid"][h["ids"] < 0].any()


def test_bad_actions_are_rejected(smoke_cfg: Config) -> None:
    env = DrivingEnv(smoke_cfg, "test")
    env.reset(options={"scenario": SCENARIOS[3]})
    with pytest.raises(ValueError, match="action must be 2 finite numbers"):
        env.step(np.array([1.0, 2.0, 3.0], dtype=np.float32))
    with pytest.raises(ValueError, match="action must be 2 finite numbers"):
        env.step(np.array([np.nan, 0.0], dtype=np.float32))


HIGHWAY_SCRIPT = """
import json, sys
from common.loading import load_config
from actors.env import DrivingEnv
from actors.scenarios import Scenario
from tests.test_env import episode_digest
cfg = load_config(sys.argv[1], ["scenario.cache_dir=" + sys.argv[2]])
print(json.dumps(episode_digest(DrivingEnv(cfg, "test"), Scenario("highway", 900003))))
"""


def test_intersection_class_attributes_do_not_leak_into_highway(smoke_cfg: Config) -> None:
    env = DrivingEnv(smoke_cfg, "test")
    run_episode(env, ConstantPolicy(), SCENARIOS[0])
    # highway-env's intersection wrote its IDM settings onto our class ...
    written = vars(IntentionVehicle)
    assert written["DISTANCE_WANTED"] == 7 and written["COMFORT_ACC_MIN"] == -3
    in_process = episode_digest(env, SCENARIOS[3])
    # ... but highway vehicles carry their own template's values as instance attributes
    assert all(v.DISTANCE_WANTED == 10.0 and v.COMFORT_ACC_MIN == -5.0 for v in env.sim.others)
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            HIGHWAY_SCRIPT,
            str(ROOT / "configs" / "smoke.yaml"),
            smoke_cfg.scenario.cache_dir,
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == in_process


def test_intentions_are_hidden_per_vehicle_and_fixed_by_the_seed(smoke_cfg: Config) -> None:
    env = DrivingEnv(smoke_cfg, "test")

    def intentions() -> list[dict[str, Any]]:
        env.reset(options={"scenario": SCENARIOS[3]})
        return [v.intention() for v in env.sim.others]

    a, b = intentions(), intentions()
    assert a == b
    speeds = {round(i["desired_speed_factor"], 6) for i in a}
    assert len(speeds) == len(a)  # drawn per vehicle
    lo, hi = smoke_cfg.scenario.desired_speed_factor
    assert all(lo <= i["desired_speed_factor"] <= hi for i in a)


def test_reset_without_a_scenario_draws_an_admitted_one(smoke_cfg: Config) -> None:
    env = DrivingEnv(smoke_cfg, "test", expert_cache=ExpertCache(smoke_cfg.scenario))
    _, info = env.reset(seed=5)
    assert env.experts.admits(info["scenario"])
    _, again = env.reset(seed=5)
    assert again["scenario"] == info["scenario"]


def test_lane_bounds_along_a_merge_route_are_highway_envs_lanes(smoke_cfg: Config) -> None:
    # each route lane's own bounds, up to its end: the acceleration lane beside b->c is drivable,
    # and it ends at c (highway-env's lanes say where the road is, not the path's bookkeeping)
    env = DrivingEnv(smoke_cfg, "test")
    env.reset(options={"scenario": Scenario("merge", 900001)})
    sim, net = env.sim, env.sim.env.road.network
    path = sim.path
    for s in np.arange(2.5, path.length - 400.0, 5.0):  # off the junctions, where two edges meet
        i = path._segment(np.array(s))
        lo, hi = float(path.l_min[i]), float(path.l_max[i])
        a, b, _ = net.get_closest_lane_index(path.position(s, 0.0), float(path.heading(s)))
        beside = net.graph[a][b]  # the route lane's edge: the lanes parallel to it
        on = [any(lane.on_lane(path.position(s, l)) for lane in beside) for l in (lo + 0.3, hi - 0.3)]
        off = [any(lane.on_lane(path.position(s, l)) for lane in beside) for l in (lo - 0.3, hi + 0.3)]
        assert all(on) and not any(off), (s, lo, hi)


def test_driving_past_the_end_of_a_lane_is_an_offroad_at_a_lane_end(smoke_cfg: Config) -> None:
    env = DrivingEnv(smoke_cfg, "test")
    env.reset(options={"scenario": Scenario("merge", 900001)})
    ego = env.sim.ego
    ego.s, ego.l = 290.0, 4.0  # in the acceleration lane beside b->c, 20 m before it ends
    ego._sync_pose()
    env.sim.env.road.objects.clear()  # merge-v1 marks the lane's end with an obstacle: the end itself here
    for _ in range(60):
        _, _, terminated, truncated, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
        if terminated or truncated:
            break
    assert info["reason"] == "offroad"
    failure = env.failure("offroad")
    assert failure is not None and failure.kind == "offroad_lane_end"
