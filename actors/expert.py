"""The privileged expert ego ("logged human driver"), run once per scenario and cached on disk.

It sees hidden intentions: it foresees every vehicle along that vehicle's *true* route and yields
to exactly those whose route crosses its own ahead of it. Its trajectory defines r_expert and the
log-divergence metric, and the static-scenario filter (expert must finish and travel >= 20 m).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from actors.cache import ScenarioCache
from actors.idm import IDMParams, conflict_idm
from actors.scenarios import Scenario, Suite
from actors.simulator import Simulator, resolve_route

FORESIGHT_TIMES = np.arange(0.0, 4.01, 0.2)


@dataclass(frozen=True)
class ExpertLog:
    pose: NDArray[np.float64]  # (T+1, 3) x, y, heading; index t = state after t steps
    speed: NDArray[np.float64]  # (T+1,)
    s: NDArray[np.float64]  # (T+1,) arc length along the reference path
    reason: str  # arrived | collision | offroad | timeout

    @property
    def success(self) -> bool:
        return self.reason == "arrived"

    @property
    def travelled_m(self) -> float:
        return float(self.s[-1] - self.s[0])

    @property
    def steps(self) -> int:
        return len(self.s) - 1

    def state_at(self, t: int) -> NDArray[np.float64]:
        """(x, y, heading, speed) at step t; after the expert's last step, its final state."""
        i = min(t, self.steps)
        return np.r_[self.pose[i], self.speed[i]]


def privileged_futures(vehicles: list[Any], times: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each vehicle's positions along its true planned route (a hidden intention) at its current speed."""
    out = np.empty((len(vehicles), len(times), 2))
    for k, v in enumerate(vehicles):
        lanes = _remaining_route(v)
        dist = v.lane.local_coordinates(v.position)[0] + max(v.speed, 0.0) * times
        for h, d in enumerate(dist):
            i = 0
            while i < len(lanes) - 1 and d > lanes[i].length:
                d -= lanes[i].length
                i += 1
            out[k, h] = lanes[i].position(float(d), 0.0)
    return out


def _remaining_route(v: Any) -> list[Any]:
    """Lane objects from the vehicle's current lane to its destination (None lane ids resolved)."""
    net = v.road.network
    route = list(v.route or [])
    current = v.lane_index
    keys = [(a, b) for a, b, _ in route]
    start = keys.index(current[:2]) if current[:2] in keys else -1
    rest = route[start + 1 :] if start >= 0 else route
    return [v.lane, *(net.get_lane(index) for index in resolve_route(net, rest, current[2]))]


def run_expert(sim: Simulator, scenario: Scenario, max_steps: int) -> ExpertLog:
    params = IDMParams()
    sim.reset(scenario)
    ego = sim.ego
    poses, speeds, ss = [ego_pose(sim)], [ego.v], [ego.s]
    reason = "timeout"
    for _ in range(max_steps):
        futures = privileged_futures(sim.others, FORESIGHT_TIMES)
        acc = conflict_idm(sim.path, ego.s, ego.v, ego.LENGTH, futures, FORESIGHT_TIMES, params)
        sim.step(acc, 0.0)
        poses.append(ego_pose(sim))
        speeds.append(ego.v)
        ss.append(ego.s)
        status = sim.status()
        if status is not None:
            reason = status
            break
    return ExpertLog(np.array(poses), np.array(speeds), np.array(ss), reason)


def ego_pose(sim: Simulator) -> NDArray[np.float64]:
    return np.array([sim.ego.position[0], sim.ego.position[1], sim.ego.heading])


class ExpertCache(ScenarioCache[ExpertLog]):
    """Expert logs on disk, keyed by scenario, the scenario config and the expert's version."""

    kind = "expert"
    # 2: ids by appearance step, traffic modes; 3: followers watch their target lane; 4: impacts crash the ego
    version = 4

    def compute(self, scenario: Scenario) -> ExpertLog:
        return run_expert(self.sim, scenario, self.cfg.max_steps)

    def encode(self, value: ExpertLog) -> dict[str, NDArray[Any]]:
        return {"pose": value.pose, "speed": value.speed, "s": value.s, "reason": np.array(value.reason)}

    def decode(self, arrays: Any) -> ExpertLog:
        return ExpertLog(arrays["pose"], arrays["speed"], arrays["s"], str(arrays["reason"]))

    def admits(self, scenario: Scenario) -> bool:
        """The static-scenario filter: the expert finishes without failure and travels far enough."""
        e = self.get(scenario)
        return e.success and e.travelled_m >= self.cfg.min_expert_travel_m


class Admission(Protocol):
    def admits(self, scenario: Scenario) -> bool: ...


MAX_REJECTED_IN_A_ROW = 100
"""Candidates in a row the filter may reject before a suite is taken to have no more to admit."""


def admitted_scenarios(suite: Suite, n: int, cache: Admission, start: int = 0) -> list[Scenario]:
    """The first n scenarios of a suite, from candidate `start` on, that pass the static-scenario
    filter; an error when the suite runs out, or after `MAX_REJECTED_IN_A_ROW` rejections in a row
    (a filter nothing passes would otherwise run the expert over the whole seed range)."""
    out: list[Scenario] = []
    rejected = 0
    for k in range(start, suite.size):
        if len(out) == n:
            break
        candidate = suite.candidate(k)
        if cache.admits(candidate):
            out.append(candidate)
            rejected = 0
            continue
        rejected += 1
        if rejected == MAX_REJECTED_IN_A_ROW:
            raise ValueError(
                f"suite '{suite.name}': {rejected} candidates in a row (up to seed {candidate.seed}) fail the "
                f"static-scenario filter, after {len(out)} of {n} admitted"
            )
    if len(out) < n:
        raise ValueError(f"suite '{suite.name}' has only {len(out)} admissible scenarios, {n} requested")
    return out
