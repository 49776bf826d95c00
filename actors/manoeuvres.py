"""The manoeuvres agents start in an episode, and how many steps a predictor takes to predict each.

A manoeuvre is read off highway-env's own lane bookkeeping, which every vehicle keeps in both
traffic modes (`replay` vehicles are highway-env's, blind to the ego):
- `lane_change` (a merge from an ending lane is one): its onset is the step MOBIL sets a target lane
  beside the current one on the same road; it is done when the vehicle's lane is that lane. A
  change abandoned before it is done is no manoeuvre.
- `junction`: its onset is the step the vehicle's route sets its next lane on a road that is one of
  several leaving the node ahead (a turn or exit choice); it is done when the vehicle leaves that
  road, or `JUNCTION_STEPS` after the onset.

A prediction made at step t predicts the manoeuvre when its most likely mode puts the agent, at
`CHECK_AFTER_STEPS` past the step the manoeuvre is done, inside the lane (half its width either
side) the agent is actually in then. The reaction latency is the steps from the onset to the first
such prediction (0: predicted at the onset); a manoeuvre not predicted by the step it is done is
missed, and counts as its whole window plus one step in the mean.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

LaneIndex = tuple[str, str, int]

JUNCTION_STEPS = 40
"""Longest window of a junction choice (4 s at dt = 0.1)."""
REACTION_KEYS = ("reaction_events", "reaction_steps", "reaction_missed")
CHECK_AFTER_STEPS = 10
"""Where a prediction is judged: this many steps after the manoeuvre is done (1 s at dt = 0.1)."""


@dataclass(frozen=True)
class Manoeuvre:
    agent: int
    kind: Literal["lane_change", "junction"]
    onset: int
    """The step it starts (observation index, as the per-step predictions)."""
    done: int
    """The step it is done: the last step at which predicting it counts."""
    check: int
    """The step a prediction is judged at."""
    lane: Any
    """The highway-env lane the agent is in at `check` (an `AbstractLane`)."""


class LaneLog:
    """Every vehicle's lane and target lane at every observed step."""

    def __init__(self) -> None:
        self.steps: list[dict[int, tuple[LaneIndex, LaneIndex]]] = []

    def reset(self) -> None:
        self.steps.clear()

    def record(self, vehicles: Sequence[Any]) -> None:
        """The lanes of the vehicles (highway-env vehicles with `agent_id`) at this step; a road
        object without a lane is left out."""
        step: dict[int, tuple[LaneIndex, LaneIndex]] = {}
        for v in vehicles:
            lane = getattr(v, "lane_index", None)
            if lane is not None:
                step[int(v.agent_id)] = (tuple(lane), tuple(getattr(v, "target_lane_index", None) or lane))
        self.steps.append(step)

    def manoeuvres(self, network: Any) -> list[Manoeuvre]:
        """Every manoeuvre started during the log whose check step is observed (module docstring)."""
        found: list[Manoeuvre] = []
        for agent in sorted({a for step in self.steps for a in step}):
            track = [step.get(agent) for step in self.steps]
            found += [m for m in self._of(agent, track, network) if m is not None]
        return found

    def _of(self, agent: int, track: list[tuple[LaneIndex, LaneIndex] | None], network: Any) -> list[Manoeuvre | None]:
        out: list[Manoeuvre | None] = []
        t = 1
        while t < len(track):
            now, before = track[t], track[t - 1]
            if now is None or before is None:
                t += 1
                continue
            (lane, target), (_, prev_target) = now, before
            if target != prev_target and target[:2] == lane[:2] and target[2] != lane[2]:
                done = _lane_change_done(track, t, lane)
                out.append(self._manoeuvre(agent, "lane_change", t, done, track, network))
                t = done + 1 if done is not None else t + 1
            elif target[:2] != prev_target[:2] and target[:2] != lane[:2] and len(network.graph[target[0]]) > 1:
                done = _junction_done(track, t, target)
                out.append(self._manoeuvre(agent, "junction", t, done, track, network))
                t += 1
            else:
                t += 1
        return out

    @staticmethod
    def _manoeuvre(
        agent: int,
        kind: Literal["lane_change", "junction"],
        onset: int,
        done: int | None,
        track: list[tuple[LaneIndex, LaneIndex] | None],
        network: Any,
    ) -> Manoeuvre | None:
        if done is None:
            return None
        check = done + CHECK_AFTER_STEPS
        if check >= len(track) or track[check] is None:
            return None
        entry = track[check]
        assert entry is not None
        return Manoeuvre(agent, kind, onset, done, check, network.get_lane(entry[0]))


def _lane_change_done(track: list[tuple[LaneIndex, LaneIndex] | None], onset: int, start: LaneIndex) -> int | None:
    """The first step from the onset whose lane is its target and not the lane it started in; None
    if the vehicle gives up (its target returns to its lane) or leaves first."""
    for t in range(onset, len(track)):
        entry = track[t]
        if entry is None:
            return None
        lane, target = entry
        if lane == target:
            return t if lane[2] != start[2] else None
    return None


def _junction_done(track: list[tuple[LaneIndex, LaneIndex] | None], onset: int, branch: LaneIndex) -> int | None:
    """The step the vehicle's lane leaves the chosen road after being on it, or the window's end."""
    entered = False
    for t in range(onset, min(len(track), onset + JUNCTION_STEPS + 1)):
        entry = track[t]
        if entry is None:
            return None
        on_branch = entry[0][:2] == branch[:2]
        if entered and not on_branch:
            return t
        entered = entered or on_branch
    return onset + JUNCTION_STEPS if entered and onset + JUNCTION_STEPS < len(track) else None


class StepPrediction(Protocol):
    ids: NDArray[np.int64]
    world: NDArray[np.float32]  # (A, M, T_f, 2)
    logits: NDArray[np.float32]  # (A, M)


def in_lane(lane: Any, point: NDArray[Any]) -> bool:
    """Whether a world point lies within half the lane's width of its centre line."""
    s, lat = lane.local_coordinates(np.asarray(point, dtype=np.float64))
    return bool(abs(lat) <= lane.width_at(s) / 2)


@dataclass(frozen=True)
class Reaction:
    kind: str
    window: int
    """Steps from the onset to the step the manoeuvre is done."""
    steps: int | None
    """The latency; None: missed."""


def reaction(m: Manoeuvre, steps: Sequence[StepPrediction]) -> Reaction | None:
    """How many steps from the onset the predictions took to predict the manoeuvre (module
    docstring); None if the agent was predicted at no step of its window."""
    judged = False
    for t in range(m.onset, min(m.done + 1, len(steps))):
        rec = steps[t]
        row = np.flatnonzero(rec.ids == m.agent)
        k = m.check - t - 1  # futures start one step after the prediction
        if not len(row) or rec.logits.shape[-1] == 0 or not 0 <= k < rec.world.shape[-2]:
            continue
        judged = True
        i = int(row[0])
        if in_lane(m.lane, rec.world[i, int(np.argmax(rec.logits[i])), k]):
            return Reaction(m.kind, m.done - m.onset, t - m.onset)
    return Reaction(m.kind, m.done - m.onset, None) if judged else None


def reactions(manoeuvres: Sequence[Manoeuvre], steps: Sequence[StepPrediction]) -> list[Reaction]:
    """The `reaction` to each manoeuvre whose agent was predicted in its window."""
    return [r for r in (reaction(m, steps) for m in manoeuvres) if r is not None]


def latency_summary(found: Sequence[Reaction]) -> dict[str, float | int | None]:
    """Pooled: `reaction_events`, `reaction_steps` (the mean latency, a missed manoeuvre counted as
    its window plus one) and `reaction_missed` (the fraction missed); None without a manoeuvre."""
    if not found:
        return dict.fromkeys(REACTION_KEYS) | {"reaction_events": 0}
    lat = [r.window + 1 if r.steps is None else r.steps for r in found]
    return {
        "reaction_events": len(found),
        "reaction_steps": float(np.mean(lat)),
        "reaction_missed": float(np.mean([r.steps is None for r in found])),
    }
