"""The driving POMDP as a gymnasium environment over real highway-env scenarios.

Action: one step of a macro-action in the Frenet frame of the ego's route, (acceleration m/s^2,
lateral speed m/s). Observation: the query-centric dict of `actors.observation`. Reward (DESIGN.md):
r = r_col + r_prog - w * r_expert. `info` carries the termination reason, the expert's state at the
same step, the reward terms, the public scene (for planners; no hidden intentions) and, on the last
step, hindsight ground-truth futures of the tracked agents for every step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from actors.expert import ExpertCache, ExpertLog
from actors.failures import BLOCKED_STEPS, LOOKBACK_STEPS, Failure, collision_class, timeout_class
from actors.geometry import ReferencePath, values_equal
from actors.manoeuvres import LaneLog, Manoeuvre
from actors.observation import AGENT_FEATURES, MAP_FEATURES, LaneMap, ObservationBuilder, TrajectoryLog
from actors.scenarios import Scenario, Suite, load_suite
from actors.simulator import EGO_ID, AgentStates, Simulator
from common.config import Config

ACTION_LOW = np.array([-8.0, -2.0], dtype=np.float32)
ACTION_HIGH = np.array([4.0, 2.0], dtype=np.float32)
TERMINAL = ("arrived", "collision", "offroad")
MAX_ADMISSION_TRIES = 100


def step_reward(r_col: float, r_prog: float, r_expert: float, expert_weight: float) -> float:
    """Paper Eq. (11): r = r_col + r_prog - 0.01 r_expert (the weight is `scenario.expert_weight`)."""
    return r_col + r_prog - expert_weight * r_expert


@dataclass(eq=False)
class Scene:
    """What a non-privileged planner may know: the ego's Frenet state, its route, observed agents."""

    path: ReferencePath
    goal_s: float
    s: float
    l: float
    speed: float
    acceleration: float
    agents: AgentStates  # the observed agents (ego first), current step
    step: int
    dt: float

    def __eq__(self, other: object) -> bool:
        return values_equal(self, other)


class DrivingEnv(gym.Env[dict[str, NDArray[Any]], NDArray[np.float32]]):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        cfg: Config,
        suite: Suite | str | None = "online",
        expert_cache: ExpertCache | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.cfg = cfg
        self.suite = load_suite(suite) if isinstance(suite, str) else suite
        self.sim = Simulator(cfg.scenario)
        self.experts = expert_cache or ExpertCache(cfg.scenario)
        self.builder = ObservationBuilder(cfg.observation)
        self.log = TrajectoryLog()
        self.lane_log = LaneLog()
        self.render_mode = render_mode
        self._lane_maps: dict[tuple[str, tuple[Any, ...]], LaneMap] = {}
        o = cfg.observation
        n_tok = o.num_agents + o.num_polylines
        big = np.float32(1e6)
        self.observation_space = spaces.Dict(  # type: ignore[assignment]
            {
                "agents": spaces.Box(-big, big, (o.num_agents, o.history_steps, len(AGENT_FEATURES)), np.float32),
                "agents_mask": spaces.MultiBinary((o.num_agents, o.history_steps)),
                "polylines": spaces.Box(-big, big, (o.num_polylines, o.waypoints, len(MAP_FEATURES)), np.float32),
                "polylines_mask": spaces.MultiBinary((o.num_polylines, o.waypoints)),
                "rel_pose": spaces.Box(-big, big, (n_tok, n_tok, 3), np.float32),
                "agent_ids": spaces.Box(-1, np.iinfo(np.int64).max, (o.num_agents,), np.int64),
                "tracked": spaces.Box(-1, o.num_agents - 1, (o.num_tracked,), np.int64),
            }
        )
        self.action_space = spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float32)
        self.scenario: Scenario | None = None
        self.expert: ExpertLog | None = None
        self._tracked_ids: list[NDArray[np.int64]] = []
        self._polylines: list[NDArray[np.intp]] = []
        self._t = 0

    # ---- gymnasium API -------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        super().reset(seed=seed)
        scenario = (options or {}).get("scenario")
        if scenario is None:
            scenario = self._draw_scenario()
        self.scenario = scenario
        self.expert = self.experts.get(scenario)
        self.sim.reset(scenario)
        key = (scenario.template, tuple(self.sim.route))
        if key not in self._lane_maps:
            self._lane_maps[key] = LaneMap(self.sim.lanes(), self.cfg.observation)
        self.builder.reset(self._lane_maps[key])
        self.log.reset()
        self.lane_log.reset()
        self._tracked_ids = []
        self._polylines = []
        self._t = 0
        obs = self._observe()
        info = {"scenario": scenario, "expert_state": self.expert.state_at(0), "scene": self.scene()}
        return obs, info

    def step(self, action: NDArray[np.float32]) -> tuple[dict[str, NDArray[Any]], float, bool, bool, dict[str, Any]]:
        if self.scenario is None or self.expert is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 2 finite numbers (acceleration, lateral speed), got {action!r}")
        acc, lat = np.clip(a, ACTION_LOW, ACTION_HIGH)
        s_before = self.sim.ego.s
        self.sim.step(float(acc), float(lat))
        self._t += 1
        obs = self._observe()
        status = self.sim.status()
        truncated = status is None and self._t >= self.cfg.scenario.max_steps
        reason = status or ("timeout" if truncated else None)
        expert_state = self.expert.state_at(self._t)
        r_prog = float(self.sim.ego.s - s_before)
        r_expert = float(np.linalg.norm(self.sim.ego.position - expert_state[:2]))
        r_col = self.cfg.scenario.collision_reward if status == "collision" else 0.0
        reward = step_reward(r_col, r_prog, r_expert, self.cfg.scenario.expert_weight)
        info: dict[str, Any] = {
            "reason": reason,
            "expert_state": expert_state,
            "r_col": r_col,
            "r_prog": r_prog,
            "r_expert": r_expert,
            "step": self._t,
            "scene": self.scene(),
        }
        if reason is not None:
            info["hindsight"] = self.hindsight_futures()
        return obs, float(reward), status in TERMINAL, bool(truncated), info

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        env = self.sim.env
        env.render_mode = "rgb_array"
        frame: NDArray[np.uint8] = env.render()
        return frame

    # ---- helpers -------------------------------------------------------------------------
    def _draw_scenario(self) -> Scenario:
        if self.suite is None:
            raise ValueError("reset() needs options={'scenario': ...} when the env has no suite")
        for _ in range(MAX_ADMISSION_TRIES):
            k = int(self.np_random.integers(self.suite.size))
            candidate = self.suite.candidate(k)
            if self.experts.admits(candidate):
                return candidate
        raise RuntimeError(f"no admissible scenario in {MAX_ADMISSION_TRIES} draws from suite '{self.suite.name}'")

    def _observe(self) -> dict[str, NDArray[Any]]:
        states = self.sim.states()
        self.log.record(states)
        self.lane_log.record(self.sim.others)
        self.builder.record(states)
        obs = self.builder.build()
        ids = obs["agent_ids"][obs["tracked"][obs["tracked"] >= 0]]
        self._tracked_ids.append(ids)
        self._polylines.append(self.builder.near)
        return obs

    def scene(self) -> Scene:
        """The public scene of the latest observation (its agents, in agent-token order)."""
        ego = self.sim.ego
        states = self.builder.current
        assert states is not None
        rows = self.builder.picked
        seen = AgentStates(states.ids[rows], states.pose[rows], states.speed[rows], states.size[rows])
        return Scene(self.sim.path, self.sim.goal_s, ego.s, ego.l, ego.v, ego.acc, seen, self._t, self.cfg.scenario.dt)

    def failure(self, reason: str | None) -> Failure | None:
        """The class of an episode that ended for `reason` without arriving (`actors.failures`)."""
        if reason in (None, "arrived"):
            return None
        if reason == "offroad":
            return Failure("offroad_lane_end" if self.sim.past_lane_end() else "offroad")
        if reason == "timeout":
            return Failure(timeout_class(self.log.recent(EGO_ID, BLOCKED_STEPS)[1]))
        partner = self.sim.collision_partner()
        if partner is None:
            return Failure("unclassified")
        other_id, influenced, width, pose = partner
        ego, _ = self.log.recent(EGO_ID, LOOKBACK_STEPS + 1)
        other = self.log.recent(other_id, LOOKBACK_STEPS + 1)[0] if other_id is not None else pose[None]
        # a track shorter than the ego's (a road object is not logged) is held at its first pose
        other = np.concatenate([np.repeat(other[:1], max(0, len(ego) - len(other)), axis=0), other])[-len(ego) :]
        kind = collision_class(self.sim.path, ego, other, (float(self.sim.ego.WIDTH), width))
        return Failure(kind, other_id, influenced)

    def manoeuvres(self) -> list[Manoeuvre]:
        """The lane changes and junction choices the other vehicles started so far (`actors.manoeuvres`)."""
        return self.lane_log.manoeuvres(self.sim.env.road.network)

    def hindsight_futures(self) -> dict[str, NDArray[Any]]:
        """Ground truth for every step so far: tracked ids and their futures in their own frames;
        and the lanes each observation held, as `EpisodeBuffer` carries them (the episode's
        distinct polylines in the world frame, and which filled each step's slots)."""
        n, tf = self.cfg.observation.num_tracked, self.cfg.observation.future_steps
        steps = len(self._tracked_ids)
        ids = np.full((steps, n), -1, dtype=np.int64)
        fut = np.zeros((steps, n, tf, 2), dtype=np.float32)
        valid = np.zeros((steps, n, tf), dtype=bool)
        for t, tracked in enumerate(self._tracked_ids):
            ids[t, : len(tracked)] = tracked
            f, v = self.log.futures(t, ids[t], tf)
            fut[t], valid[t] = f, v
        return {"ids": ids, "futures": fut, "valid": valid, **self.episode_lanes()}

    def episode_lanes(self) -> dict[str, NDArray[Any]]:
        """lanes (U, N_w, 3) world x, y, heading of the distinct polylines the episode's
        observations held (zeros where a waypoint does not exist), lanes_valid (U, N_w), and
        lane_index (T + 1, L): which of them filled each observation's polyline slots, -1 where
        none did (one row per observation; a prediction buffer keeps its decisions' T)."""
        lane_map = self.builder.lane_map
        assert lane_map is not None, "reset() gives the builder its lane map"
        seen = [near for near in self._polylines if len(near)]
        used = np.unique(np.concatenate(seen)) if seen else np.zeros(0, dtype=np.intp)
        index = np.full((len(self._polylines), self.cfg.observation.num_polylines), -1, dtype=np.int32)
        for t, near in enumerate(self._polylines):
            index[t, : len(near)] = np.searchsorted(used, near)
        valid = lane_map.mask[used]
        points = np.concatenate([lane_map.xy[used], lane_map.heading[used][..., None]], axis=-1)
        lanes = np.where(valid[..., None], points, 0.0).astype(np.float32)
        return {"lanes": lanes, "lanes_valid": valid, "lane_index": index}
