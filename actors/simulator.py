"""One highway-env road driven at dt with our kinematic ego; the only module that touches highway-env.

`reset` builds the scene with highway-env's own `reset(seed)` (its spawn logic, its RNG), then swaps
its ego for a `KinematicEgo` on the same pose and route. `step` advances the road the way
`AbstractEnv.step` does at simulation_frequency == policy_frequency, without computing
highway-env's observation and reward, which we do not use. Every road's lane and neighbour queries
run in plain floats (`actors.road_queries`: the same answers, bit for bit). With `scenario.traffic = replay`
the road gets the ego-blind perception of `actors.traffic`; `detach_ego` takes the ego off the road
altogether, which is how a scenario's ego-free log is recorded (`actors.scenario_log`).

Agent ids depend only on when a vehicle appears: the k-th vehicle present at reset gets k, the k-th
to appear after step t gets ID_STRIDE * t + k. So a spawn that happens in one run of a scenario and
not in another (a blocked spawn point) never renumbers the vehicles after it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers the environments)
import numpy as np
from numpy.typing import NDArray

from actors.geometry import ReferencePath, values_equal
from actors.road_queries import use_float_queries
from actors.road_screening import use_screened_tests
from actors.scenarios import TEMPLATES, Scenario
from actors.traffic import ego_hidden, make_ego_blind
from actors.vehicles import IntentionVehicle, KinematicEgo
from common.config import ScenarioConfig

EGO_ID = 0
ID_STRIDE = 1000  # more vehicles than this never appear in one step
PATH_EXTENSION_M = 400.0  # route continues straight past its end so an 8 s plan never runs off it


@dataclass(eq=False)
class AgentStates:
    """All vehicles at one step, ego first. Arrays of length V."""

    ids: NDArray[np.int64]
    pose: NDArray[np.float64]  # (V, 3) x, y, heading
    speed: NDArray[np.float64]
    size: NDArray[np.float64]  # (V, 2) length, width

    def __eq__(self, other: object) -> bool:
        return values_equal(self, other)

    @property
    def velocity(self) -> NDArray[np.float64]:
        h = self.pose[:, 2]
        return np.stack([np.cos(h), np.sin(h)], axis=1) * self.speed[:, None]


def resolve_route(net: Any, route: list[Any], lane_id: int) -> list[tuple[str, str, int]]:
    """highway-env routes leave lane ids None past the first lane: keep the previous id (clipped)."""
    out: list[tuple[str, str, int]] = []
    for a, b, i in route:
        lane_id = min(i if i is not None else lane_id, len(net.graph[a][b]) - 1)
        out.append((a, b, lane_id))
    return out


def _sample_lane(lane: Any, start: float, stop: float, spacing: float) -> NDArray[np.float64]:
    # straight lanes need only their ends; curved ones are sampled finely
    if type(lane).__name__ == "StraightLane":
        s = np.array([start, stop])
    else:
        s = np.r_[np.arange(start, stop, spacing), stop]
    return np.array([lane.position(float(x), 0.0) for x in s])


class Simulator:
    def __init__(self, cfg: ScenarioConfig) -> None:
        self.cfg = cfg
        self._envs: dict[str, Any] = {}
        self.env: Any = None
        self.ego: KinematicEgo
        self.path: ReferencePath
        self.goal_s = 0.0
        self.route: list[tuple[str, str, int]] = []
        self.steps = 0
        self.template = ""
        self._influenced: set[int] = set()
        self._influenced_before: set[int] = set()

    # ---- scene construction -------------------------------------------------------------
    def reset(self, scenario: Scenario) -> None:
        template = TEMPLATES[scenario.template]
        IntentionVehicle.profile = template.profile(self.cfg)
        if scenario.template not in self._envs:
            self._envs[scenario.template] = gym.make(template.env_id, config=template.env_config(self.cfg)).unwrapped
        env = self._envs[scenario.template]
        env.reset(seed=scenario.seed)
        self.env = env
        self.template = scenario.template
        stock_ego = env.vehicle
        self.route = self._plan_route(stock_ego)
        self.path, lane_starts = self._build_path(self.route)
        s0, _ = self.path.project(stock_ego.position)
        self.goal_s = self._goal(template.goal_rule, lane_starts, float(s0))
        ego = KinematicEgo(env.road, self.path, float(s0), 0.0, float(stock_ego.speed))
        ego.agent_id = EGO_ID
        road_vehicles = env.road.vehicles
        road_vehicles[road_vehicles.index(stock_ego)] = ego
        env.controlled_vehicles = [ego]
        use_float_queries(env.road)
        use_screened_tests(env.road)
        if self.cfg.traffic == "replay":
            make_ego_blind(env.road, ego)
        self.ego = ego
        self.steps = 0
        self._influenced = set()
        self._influenced_before = set()
        self._assign_ids()

    def detach_ego(self) -> None:
        """Take the ego off the road: the other vehicles drive as if it did not exist."""
        self.env.road.vehicles = [v for v in self.env.road.vehicles if v is not self.ego]

    def _plan_route(self, vehicle: Any) -> list[tuple[str, str, int]]:
        net = self.env.road.network
        route = list(vehicle.route or [vehicle.lane_index])
        resolved = resolve_route(net, route, route[0][2] or 0)
        if vehicle.route:
            return resolved
        # no planned route (merge, highway): follow the lane graph to its end
        while resolved[-1][1] in net.graph and len(resolved) < 32:
            a, b, i = resolved[-1]
            nexts = net.graph[b]
            if len(nexts) != 1:
                break
            ((c, lanes),) = nexts.items()
            resolved.append((b, c, min(i, len(lanes) - 1)))
        return resolved

    def _build_path(self, route: list[tuple[str, str, int]]) -> tuple[ReferencePath, dict[tuple[str, str, int], float]]:
        net = self.env.road.network
        pieces: list[NDArray[np.float64]] = []
        limits: list[NDArray[np.float64]] = []
        bounds: list[NDArray[np.float64]] = []
        starts: dict[tuple[str, str, int], float] = {}
        s = 0.0
        for k, index in enumerate(route):
            lane = net.get_lane(index)
            length = min(float(lane.length), 5000.0)
            pts = _sample_lane(lane, 0.0, length, 0.5)
            starts[index] = s
            s += length
            # a point's limit and bounds are those of the segment that starts at it, so each lane
            # keeps its own start and leaves its end to the next lane (the junction point)
            pieces.append(pts if k == len(route) - 1 else pts[:-1])
            limits.append(np.full(len(pieces[-1]), float(lane.speed_limit or 30.0)))
            bounds.append(np.tile(self._lateral_bounds(index), (len(pieces[-1]), 1)))
        pts = np.concatenate(pieces)
        lim = np.concatenate(limits)
        bnd = np.concatenate(bounds)
        d = pts[-1] - pts[-2]
        pts = np.vstack([pts, pts[-1] + d / np.linalg.norm(d) * PATH_EXTENSION_M])
        return ReferencePath(pts, np.r_[lim, lim[-1]], np.vstack([bnd, bnd[-1]])), starts

    def _lateral_bounds(self, index: tuple[str, str, int]) -> NDArray[np.float64]:
        """(l_min, l_max) of the road beside a route lane: its parallel lanes' offsets +- half width."""
        a, b, i = index
        lanes = self.env.road.network.graph[a][b]
        ref = lanes[i]
        mid = ref.position(0.5 * float(min(ref.length, 100.0)), 0.0)
        offsets = []
        for lane in lanes:
            s_other, _ = lane.local_coordinates(mid)
            _, lat = ref.local_coordinates(lane.position(s_other, 0.0))
            offsets.append((lat - lane.width / 2.0, lat + lane.width / 2.0))
        o = np.array(offsets)
        return np.array([o[:, 0].min(), o[:, 1].max()])

    def _goal(self, rule: str, starts: dict[tuple[str, str, int], float], s0: float) -> float:
        kind, _, arg = rule.partition(":")
        if kind == "after":
            prefix, offset = arg.split(":")
            for index, start in starts.items():
                if index[0].startswith(prefix):
                    return start + float(offset)
        if kind == "route_end":
            last = self.route[-1]
            return starts[last] + float(self.env.road.network.get_lane(last).length)
        if kind == "absolute":
            return float(arg)
        if kind == "travel":
            return s0 + self.cfg.highway_route_m
        raise ValueError(f"unknown goal rule {rule!r}")

    # ---- dynamics -----------------------------------------------------------------------
    def step(self, acceleration: float, lateral_speed: float) -> None:
        env = self.env
        self.ego.command(acceleration, lateral_speed)
        env.time += self.cfg.dt
        env.road.act()
        env.road.step(self.cfg.dt)
        env.steps += 1
        if self.template == "intersection":
            # IntersectionEnv.step does this after the simulation step: vehicles leave and spawn
            env._clear_vehicles()
            # highway-env refuses a spawn within 15 m of any vehicle; a log knows no ego, so a replay
            # road hides it (a reactive road has no ego to hide: its vehicles see the ego)
            with ego_hidden(env.road):
                env._spawn_vehicle(spawn_probability=env.config["spawn_probability"])
        self.steps += 1
        self._assign_ids()
        # kept for the whole episode: a vehicle that leaves the road stays influenced
        self._influenced_before = set(self._influenced)
        self._influenced |= {int(v.agent_id) for v in self.others if getattr(v, "ego_influenced", False)}

    def _assign_ids(self) -> None:
        # road.vehicles order is deterministic, so ids are reproducible per scenario seed
        new = [v for v in self.env.road.vehicles if getattr(v, "agent_id", None) is None]
        if len(new) >= ID_STRIDE:
            raise RuntimeError(f"{len(new)} vehicles appeared in one step; ids allow {ID_STRIDE - 1}")
        for k, v in enumerate(new, start=1):
            v.agent_id = ID_STRIDE * self.steps + k

    # ---- state queries ------------------------------------------------------------------
    def lanes(self) -> list[tuple[Any, bool]]:
        """Every lane of the road network with whether it is on the ego's route."""
        on_route = set(self.route)
        return [
            (lane, (a, b, i) in on_route)
            for a, tos in self.env.road.network.graph.items()
            for b, lanes in tos.items()
            for i, lane in enumerate(lanes)
        ]

    @property
    def others(self) -> list[Any]:
        return [v for v in self.env.road.vehicles if v is not self.ego]

    def states(self) -> AgentStates:
        vehicles = [self.ego, *self.others]
        return AgentStates(
            ids=np.array([v.agent_id for v in vehicles], dtype=np.int64),
            pose=np.array([[v.position[0], v.position[1], v.heading] for v in vehicles]),
            speed=np.array([v.speed for v in vehicles], dtype=np.float64),
            size=np.array([[v.LENGTH, v.WIDTH] for v in vehicles], dtype=np.float64),
        )

    def influenced_ids(self) -> set[int]:
        """Ids of the vehicles whose decisions have read the ego (directly or through another) so
        far this episode, those that have since left the road included."""
        return set(self._influenced)

    def collision_partner(self) -> tuple[int | None, bool | None, float, NDArray[np.float64]] | None:
        """The crashed vehicle or road object nearest the ego: its id and whether it was
        ego-influenced before this step (a collision with the ego marks it; both None for an
        object), its width and its pose now; None if nothing crashed."""
        crashed = [v for v in [*self.others, *self.env.road.objects] if v.crashed]
        if not crashed:
            return None
        v = min(crashed, key=lambda u: float(np.linalg.norm(u.position - self.ego.position)))
        agent_id = getattr(v, "agent_id", None)
        influenced = None if agent_id is None else agent_id in self._influenced_before
        return agent_id, influenced, float(v.WIDTH), np.array([*v.position, v.heading])

    def past_lane_end(self, reach_m: float = 20.0) -> bool:
        """Whether the ego is within half a lane width of a lane that ends without a continuation
        of the same index, less than `reach_m` past that end."""
        graph = self.env.road.network.graph
        for tos in graph.values():
            for b, lanes in tos.items():
                for i, lane in enumerate(lanes):
                    if any(len(after) > i for after in graph.get(b, {}).values()):
                        continue  # the lane goes on
                    s, lat = lane.local_coordinates(self.ego.position)
                    if 0.0 <= s - lane.length < reach_m and abs(lat) < lane.width / 2.0:
                        return True
        return False

    @property
    def crashed(self) -> bool:
        return bool(self.ego.crashed)

    @property
    def on_road(self) -> bool:
        return bool(self.ego.on_road)

    @property
    def arrived(self) -> bool:
        return self.ego.s >= self.goal_s

    def status(self) -> str | None:
        """Why the episode ends now ('collision', 'offroad', 'arrived'), or None if it goes on."""
        if self.crashed:
            return "collision"
        if not self.on_road:
            return "offroad"
        if self.arrived:
            return "arrived"
        return None
