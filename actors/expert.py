"""The privileged expert ego ("logged human driver"), run once per scenario and cached on disk.

It sees hidden intentions: it foresees every vehicle along that vehicle's *true* route and yields
to exactly those whose route crosses its own ahead of it. Its trajectory defines r_expert and the
log-divergence metric, and the static-scenario filter (expert must finish and travel >= 20 m).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from actors.idm import IDMParams, conflict_idm
from actors.scenarios import Scenario, Suite
from actors.simulator import Simulator, resolve_route
from common.config import ScenarioConfig

log = logging.getLogger(__name__)
EXPERT_VERSION = 1  # bump when the expert's behaviour changes: old cache entries are then ignored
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


class ExpertCache:
    """Expert logs on disk, keyed by scenario, the scenario config and EXPERT_VERSION."""

    def __init__(self, cfg: ScenarioConfig, sim: Simulator | None = None) -> None:
        self.cfg = cfg
        self.sim = sim or Simulator(cfg)
        keyed = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "cache_dir"}
        digest = hashlib.sha256(json.dumps(keyed, sort_keys=True).encode()).hexdigest()[:12]
        self.dir = Path(cfg.cache_dir) / f"expert-v{EXPERT_VERSION}-{digest}"
        self._memo: dict[Scenario, ExpertLog] = {}

    def path(self, scenario: Scenario) -> Path:
        return self.dir / f"{scenario.template}-{scenario.seed}.npz"

    def get(self, scenario: Scenario) -> ExpertLog:
        if scenario in self._memo:
            return self._memo[scenario]
        f = self.path(scenario)
        result: ExpertLog | None = None
        if f.is_file():
            try:
                with np.load(f) as z:
                    result = ExpertLog(z["pose"], z["speed"], z["s"], str(z["reason"]))
            except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
                # a cache entry is derived data: recompute it rather than fail the run
                log.warning("expert cache entry %s is unreadable (%s); recomputing", f, exc)
        if result is None:
            result = run_expert(self.sim, scenario, self.cfg.max_steps)
            self.dir.mkdir(parents=True, exist_ok=True)
            tmp = f.with_suffix(f".{os.getpid()}.tmp.npz")
            np.savez(tmp, pose=result.pose, speed=result.speed, s=result.s, reason=result.reason)
            os.replace(tmp, f)
        self._memo[scenario] = result
        return result

    def admits(self, scenario: Scenario) -> bool:
        """The static-scenario filter: the expert finishes without failure and travels far enough."""
        e = self.get(scenario)
        return e.success and e.travelled_m >= self.cfg.min_expert_travel_m


def admitted_scenarios(suite: Suite, n: int, cache: ExpertCache, start: int = 0) -> list[Scenario]:
    """The first n scenarios of a suite, from candidate `start` on, that pass the static-scenario filter."""
    out: list[Scenario] = []
    for k in range(start, suite.size):
        if len(out) == n:
            return out
        candidate = suite.candidate(k)
        if cache.admits(candidate):
            out.append(candidate)
    raise ValueError(f"suite '{suite.name}' has only {len(out)} admissible scenarios, {n} requested")
