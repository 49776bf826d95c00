"""A scenario's log: the other vehicles' ego-free roll-out, recorded once and cached beside the expert.

In `replay` traffic a vehicle's future does not depend on the ego until it perceives it (see
`actors.traffic`), so this roll-out is what a recorded driving log is to the paper: the agents'
true futures, exact for every vehicle the ego has not influenced. `LogPredictor` reads it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from actors.cache import ScenarioCache
from actors.scenarios import Scenario
from actors.simulator import Simulator
from common.config import ScenarioConfig

F = NDArray[np.float64]


@dataclass(frozen=True)
class ScenarioLog:
    ids: NDArray[np.int64]  # (K,) every vehicle but the ego that ever appears
    pose: F  # (S, K, 3) x, y, heading at step 0 .. S-1; NaN where absent
    speed: F  # (S, K)

    @property
    def present(self) -> NDArray[np.bool_]:
        return np.isfinite(self.pose[..., 0])

    @cached_property
    def columns(self) -> dict[int, int]:
        """Agent id -> its column in `pose` and `speed`."""
        return {int(i): k for k, i in enumerate(self.ids)}

    def on_log(self, ids: NDArray[np.int64], t: int, where: F) -> NDArray[np.bool_]:
        """Which agents are exactly where their log has them at step t (positions `where` (A, 2)):
        those the ego has not moved off their log."""
        out = np.zeros(len(ids), dtype=bool)
        for a, agent in enumerate(ids):
            k = self.columns.get(int(agent))
            out[a] = k is not None and t < len(self.pose) and np.array_equal(self.pose[t, k, :2], where[a])
        return out

    def futures(
        self, ids: NDArray[np.int64], t: int, steps: int, where: F | None = None
    ) -> tuple[F, NDArray[np.bool_], NDArray[np.int64]]:
        """Positions at the `steps` logged steps after step t, (A, steps, 2), whether each was logged,
        and the log step each agent's future starts from.

        With `where` (A, 2), the agents' positions now: an agent that is not where its log has it
        at step t (it has reacted to the ego) continues along its logged path from the logged
        point nearest to it, so a vehicle held up behind the ego is predicted to follow its own
        path late rather than to jump ahead of where it is. An agent absent from the log has no
        logged future."""
        out = np.zeros((len(ids), steps, 2))
        ok = np.zeros((len(ids), steps), dtype=bool)
        start = np.full(len(ids), t, dtype=np.int64)
        on_log = self.on_log(ids, t, where) if where is not None else np.ones(len(ids), dtype=bool)
        for a, agent in enumerate(ids):
            k = self.columns.get(int(agent))
            if k is None:
                continue
            track = self.pose[:, k, :2]
            s = t
            if where is not None and not on_log[a]:
                d = np.linalg.norm(track - where[a], axis=1)
                if not np.isfinite(d).any():
                    continue
                s = int(np.nanargmin(d))
            elif t >= len(track) or not np.isfinite(track[t, 0]):
                continue
            seg = track[s + 1 : s + 1 + steps]
            valid = np.isfinite(seg[:, 0])
            out[a, : len(seg)][valid] = seg[valid]
            ok[a, : len(seg)] = valid
            start[a] = s
        return out, ok, start


def record_log(sim: Simulator, scenario: Scenario, steps: int) -> ScenarioLog:
    """Reset the scenario, take the ego off the road and roll the traffic out for `steps` steps."""
    sim.reset(scenario)
    sim.detach_ego()
    frames: list[dict[int, tuple[float, float, float, float]]] = []
    for t in range(steps + 1):
        if t:
            sim.step(0.0, 0.0)
        frames.append(
            {int(v.agent_id): (v.position[0], v.position[1], v.heading, v.speed) for v in sim.env.road.vehicles}
        )
    ids = np.array(sorted({i for f in frames for i in f}), dtype=np.int64)
    col = {int(i): k for k, i in enumerate(ids)}
    table = np.full((steps + 1, len(ids), 4), np.nan)
    for t, f in enumerate(frames):
        for i, row in f.items():
            table[t, col[i]] = row
    return ScenarioLog(ids, table[..., :3], table[..., 3])


class LogCache(ScenarioCache[ScenarioLog]):
    """Scenario logs on disk, long enough for a prediction horizon past the episode's time limit."""

    kind = "log"
    version = 1

    def __init__(self, cfg: ScenarioConfig, future_steps: int, sim: Simulator | None = None) -> None:
        super().__init__(cfg, sim)
        self.steps = cfg.max_steps + future_steps
        self.dir = self.dir.with_name(f"{self.dir.name}-h{self.steps}")

    def compute(self, scenario: Scenario) -> ScenarioLog:
        return record_log(self.sim, scenario, self.steps)

    def encode(self, value: ScenarioLog) -> dict[str, NDArray[Any]]:
        return {"ids": value.ids, "pose": value.pose, "speed": value.speed}

    def decode(self, arrays: Any) -> ScenarioLog:
        return ScenarioLog(arrays["ids"], arrays["pose"], arrays["speed"])
