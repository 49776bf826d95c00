"""The `replay` traffic: agents ignore the ego except to avoid rear-ending it; the scenario log; the log oracle."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TypeVar

import numpy as np
import pytest

from actors.env import DrivingEnv, Scene
from actors.episode import run_episode
from actors.expert import ExpertCache
from actors.geometry import ReferencePath
from actors.policies import IDMPolicy, make_policy
from actors.predictors import LogPredictor
from actors.scenario_log import LogCache, ScenarioLog, record_log
from actors.scenarios import Scenario, load_suite
from actors.simulator import AgentStates, Simulator
from common.config import Config, ConfigError, ScenarioConfig
from common.loading import load_config
from tests.conftest import ROOT

STEPS = 120


@pytest.fixture(scope="module")
def scfg(smoke_cfg: Config) -> ScenarioConfig:
    return dataclasses.replace(smoke_cfg.scenario, max_steps=STEPS, traffic="replay")


def place_ego(sim: Simulator, s: float, lateral: float = 0.0) -> None:
    """Put the ego at rest at arc length s (and lateral offset) of its route."""
    ego = sim.ego
    ego.s, ego.l, ego.v = s, lateral, 0.0
    ego._sync_pose()


def stand_still(sim: Simulator, steps: int) -> list[dict[int, tuple[float, float, float]]]:
    """Step with the ego at rest; each step's (x, y, speed) of every other vehicle by id."""
    out = []
    for _ in range(steps):
        sim.step(0.0, 0.0)
        out.append({int(v.agent_id): (v.position[0], v.position[1], v.speed) for v in sim.others})
    return out


def logged(log: ScenarioLog, agent: int, t: int) -> np.ndarray:
    k = int(np.flatnonzero(log.ids == agent)[0])
    return np.r_[log.pose[t, k, :2], log.speed[t, k]]


def find_meeting(sim: Simulator, log: ScenarioLog, crossing: bool) -> tuple[int, float, int] | None:
    """An agent whose logged path passes over the ego's route: (agent id, route s, step), either
    across it (heading differs by more than 60 degrees) or along it from behind, on the ego's
    entry lane behind its start (where no other traffic passes)."""
    path = sim.path
    start = sim.ego.s
    for t in range(30, STEPS - 20):
        for k, agent in enumerate(log.ids):
            x, y, h = log.pose[t, k]
            if not np.isfinite(x):
                continue
            s, lat = path.project(np.array([x, y]))
            if abs(lat) > 0.5 or s < 5.0:
                continue
            gap = abs(np.angle(np.exp(1j * (h - path.heading(s)))))
            first = np.flatnonzero(np.isfinite(log.pose[:, k, 0]))[0]
            if crossing and gap > np.pi / 3:
                return int(agent), float(s), t
            if not crossing and gap < 0.2 and first > 0 and t - first > 20 and s < start:
                return int(agent), float(s), t
    return None


T = TypeVar("T")


def first_intersection_with(
    scfg: ScenarioConfig, find: Callable[[Simulator, ScenarioLog], T | None], what: str
) -> tuple[Scenario, Simulator, ScenarioLog, T]:
    """The first of the first 40 `test` intersections whose log has what `find` looks for; the
    simulator comes back reset to that scenario."""
    sim = Simulator(scfg)
    suite = load_suite("test")
    for k in range(40):
        scenario = suite.candidate(k)
        if scenario.template != "intersection":
            continue
        log = record_log(sim, scenario, STEPS)
        sim.reset(scenario)
        found = find(sim, log)
        if found is not None:
            return scenario, sim, log, found
    raise AssertionError(f"no intersection scenario with {what} in the first 40 test candidates")


def intersection_meeting(scfg: ScenarioConfig, crossing: bool) -> tuple[Scenario, int, float, int, ScenarioLog]:
    scenario, _, log, found = first_intersection_with(
        scfg, lambda sim, log: find_meeting(sim, log, crossing), "such a meeting"
    )
    return (scenario, *found, log)


def test_a_crossing_vehicle_does_not_slow_for_an_ego_stopped_in_its_path(scfg: ScenarioConfig) -> None:
    scenario, agent, s, t_meet, log = intersection_meeting(scfg, crossing=True)
    speeds = {}
    for traffic in ("replay", "reactive"):
        sim = Simulator(dataclasses.replace(scfg, traffic=traffic))
        sim.reset(scenario)
        place_ego(sim, s)
        frames = stand_still(sim, t_meet)
        # up to a second before it reaches the ego's position
        speeds[traffic] = np.array([f[agent][2] for f in frames[: t_meet - 10] if agent in f])
    expected = np.array([logged(log, agent, t + 1)[2] for t in range(len(speeds["replay"]))])
    np.testing.assert_array_equal(speeds["replay"], expected)
    assert (speeds["reactive"] < expected[: len(speeds["reactive"])] - 1.0).any(), "reactive traffic yields"


def test_a_vehicle_behind_the_ego_brakes_and_does_not_hit_it(scfg: ScenarioConfig) -> None:
    scenario, agent, s, t_meet, log = intersection_meeting(scfg, crossing=False)
    sim = Simulator(scfg)
    sim.reset(scenario)
    place_ego(sim, s)
    frames = stand_still(sim, STEPS)
    assert not sim.crashed
    ego_xy = sim.ego.position
    gaps = [np.hypot(f[agent][0] - ego_xy[0], f[agent][1] - ego_xy[1]) for f in frames if agent in f]
    assert min(gaps) > 1.5, "the follower keeps a gap"
    assert frames[-1][agent][2] < 0.5, "and waits behind the ego"
    assert agent in sim.influenced_ids()


@pytest.mark.parametrize("template", ["intersection", "roundabout", "merge", "highway"])
def test_with_the_ego_far_away_the_agents_drive_their_log(scfg: ScenarioConfig, template: str) -> None:
    suite = load_suite("test")
    scenario = next(c for c in map(suite.candidate, range(100)) if c.template == template)
    cache = LogCache(scfg, 0)
    log = cache.get(scenario)
    sim = Simulator(scfg)
    sim.reset(scenario)
    place_ego(sim, 0.0, lateral=500.0)
    for t, frame in enumerate(stand_still(sim, STEPS), start=1):
        present = {int(i) for i in log.ids[log.present[t]]}
        assert set(frame) == present, f"step {t}"
        for agent, state in frame.items():
            np.testing.assert_array_equal(np.array(state), logged(log, agent, t), err_msg=f"step {t} agent {agent}")
    assert not sim.influenced_ids()


SMOKE_SCENARIOS = [Scenario("intersection", 900000), Scenario("roundabout", 900006), Scenario("highway", 900003)]


@pytest.mark.parametrize(
    ("config", "policy", "scenarios"),
    [
        ("smoke.yaml", "idm", SMOKE_SCENARIOS),
        ("smoke.yaml", "mcts", SMOKE_SCENARIOS),
        # MCTS on the log drives among vehicles it influences here
        ("experiments/results.yaml", "mcts", [Scenario("highway", 900003)]),
    ],
)
def test_the_log_oracle_predicts_exactly_what_uninfluenced_agents_do(
    smoke_cfg: Config, config: str, policy: str, scenarios: list[Scenario]
) -> None:
    cfg = load_config(
        ROOT / "configs" / config,
        [f"scenario.cache_dir={smoke_cfg.scenario.cache_dir}", "planner.prior=uniform", "planner.iterations=5"],
    )
    o = cfg.observation
    env = DrivingEnv(cfg, None, expert_cache=ExpertCache(cfg.scenario))
    predictor = LogPredictor(LogCache(cfg.scenario, o.future_steps), o.future_steps, cfg.scenario.dt)
    agent = IDMPolicy() if policy == "idm" else make_policy("mcts", cfg)
    compared = 0
    for scenario in scenarios:
        result = run_episode(env, agent, scenario, predictor)
        assert result.hindsight is not None
        truth = result.hindsight
        for t, rec in enumerate(result.predictions):
            for a, agent_id in enumerate(rec.ids):
                if int(agent_id) in result.influenced:
                    continue
                np.testing.assert_array_equal(np.exp(rec.logits[a]), [1.0, 0.0])
                valid = truth["valid"][t, a]
                np.testing.assert_allclose(rec.local[a, 0][valid], truth["futures"][t, a][valid], atol=1e-3)
                compared += int(valid.sum())
    assert compared > 500


def test_cache_entries_of_the_two_modes_never_mix(scfg: ScenarioConfig) -> None:
    scenario = Scenario("intersection", 900000)
    caches = {t: ExpertCache(dataclasses.replace(scfg, traffic=t)) for t in ("replay", "reactive")}
    logs = {t: LogCache(dataclasses.replace(scfg, traffic=t), 20) for t in ("replay", "reactive")}
    assert caches["replay"].path(scenario) != caches["reactive"].path(scenario)
    assert logs["replay"].path(scenario) != logs["reactive"].path(scenario)
    experts = {t: c.get(scenario) for t, c in caches.items()}
    for t, c in caches.items():
        with np.load(c.path(scenario)) as z:
            np.testing.assert_array_equal(z["pose"], experts[t].pose)
    # the expert drives differently when traffic yields to it
    assert not np.array_equal(experts["replay"].pose, experts["reactive"].pose)


def test_an_unknown_traffic_mode_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match=r"scenario.traffic.*\['replay', 'reactive'\].*nonsense"):
        load_config(ROOT / "configs" / "smoke.yaml", ["scenario.traffic=nonsense"])


def test_an_agent_that_left_its_log_is_predicted_along_its_logged_path_from_where_it_is() -> None:
    track = np.stack([np.arange(10.0), np.zeros(10), np.zeros(10)], axis=1)  # 1 m per step along x
    log = ScenarioLog(np.array([7]), track[:, None, :], np.ones((10, 1)))
    on_log, ok, start = log.futures(np.array([7]), 6, 3, where=track[6:7, :2])
    np.testing.assert_array_equal(on_log[0], track[7:10, :2])
    assert ok.all() and start[0] == 6
    # held up: at step 6 it is where its log had it at step 2
    late, ok, start = log.futures(np.array([7]), 6, 3, where=np.array([[2.1, 0.0]]))
    np.testing.assert_array_equal(late[0], track[3:6, :2])
    assert ok.all() and start[0] == 2
    # an agent the log never saw has no logged future
    assert not log.futures(np.array([8]), 6, 3, where=np.zeros((1, 2)))[1].any()


def test_an_agent_off_its_log_gets_two_stated_guesses_and_one_on_it_its_log() -> None:
    track = np.stack([np.arange(10.0), np.zeros(10), np.zeros(10)], axis=1)  # 1 m per step along x
    log = ScenarioLog(np.array([7, 8]), np.stack([track, track + [0.0, 4.0, 0.0]], axis=1), np.full((10, 2), 10.0))
    predictor = LogPredictor(None, 3, 0.1)  # type: ignore[arg-type]  # the log is set below, not cached
    predictor.log = log
    # agent 7 where its log has it at step 4; agent 8 held up 2 m behind its logged point, turning
    pose = np.array([[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [2.0, 4.0, 0.3]])
    agents = AgentStates(np.array([0, 7, 8]), pose, np.array([5.0, 10.0, 10.0]), np.tile([5.0, 2.0], (3, 1)))
    path = ReferencePath(np.array([[0.0, 0.0], [100.0, 0.0]]))
    scene = Scene(path, 100.0, 0.0, 0.0, 5.0, 0.0, agents, 4, 0.1)
    pred = predictor.predict({"tracked": np.array([1, 2])}, scene)
    np.testing.assert_array_equal(pred.probs, [[1.0, 0.0], [0.5, 0.5]])
    np.testing.assert_array_equal(pred.traj[0, 0], track[5:8, :2])
    np.testing.assert_array_equal(pred.traj[1, 0], track[3:6, :2] + [0.0, 4.0])  # its logged path, late
    held = pose[2, :2] + 10.0 * 0.1 * np.arange(1, 4)[:, None] * [np.cos(0.3), np.sin(0.3)]
    np.testing.assert_allclose(pred.traj[1, 1], held)  # its current state continued


def spawn_on_entry_lane(sim: Simulator, log: ScenarioLog) -> tuple[int, int, float] | None:
    """A vehicle the log spawns on the ego's own entry lane: (id, first step, route s)."""
    for col, agent in enumerate(log.ids):
        first = int(np.flatnonzero(log.present[:, col])[0])
        s, lat = sim.path.project(log.pose[first, col, :2])
        if first > 0 and s < 12.0 and abs(lat) < 1.0:
            return int(agent), first, float(s)
    return None


def test_a_spawn_ignores_the_ego(scfg: ScenarioConfig) -> None:
    # highway-env refuses a spawn within 15 m of any vehicle; a log knows no ego, so neither may replay
    _, sim, _, (agent, first, s) = first_intersection_with(scfg, spawn_on_entry_lane, "a spawn on the ego's entry lane")
    place_ego(sim, s)
    frames = stand_still(sim, first)
    assert agent in frames[first - 1], "the vehicle spawned beside the ego, as in the log"
