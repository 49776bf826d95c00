"""What actors send and the learner consumes: columnar transition chunks and episode prediction buffers.

Plain numpy containers, so the same objects run in one process, over Ray, and through the wire
codec. Transitions hold the frozen encoder's ego token z^e (f_theta never changes online, so a
stored latent is exactly what the current encoder would give).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray


@dataclass
class Transitions:
    """A chunk of transitions, one array per field (row i = transition i)."""

    z: NDArray[np.float32]  # (n, D) ego token at t
    action: NDArray[np.int64]  # (n,) option index
    reward: NDArray[np.float32]  # (n,)
    z_next: NDArray[np.float32]  # (n, D)
    done: NDArray[np.bool_]  # (n,) terminal (not time-limit truncation)
    version: NDArray[np.int64]  # (n,) weight version that acted

    def __len__(self) -> int:
        return len(self.action)

    def take(self, rows: NDArray[np.bool_] | NDArray[np.int64]) -> Transitions:
        """The rows selected by a boolean mask or an index array."""
        return Transitions(*(getattr(self, f.name)[rows] for f in fields(self)))

    @classmethod
    def concat(cls, parts: list[Transitions]) -> Transitions:
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))


@dataclass
class EpisodeBuffer:
    """One episode's prediction buffer: per step the tracked agents' latents, filled in hindsight.

    z (T, N, D) latent observations of the tracked agents; ids (T, N), -1 for empty slots;
    ego_plan (T, N, T_o, 3) the ego's previous planned trajectory in each agent's current frame;
    anchor (T, N, R, K, 2) each agent's anchors' points (what the decoder's modes are residuals on);
    pose (T, N, 3) each agent's world x, y, heading (its frame at that step: consecutive
    predictions are compared in one frame); futures (T, N, T_f, 2) and future_valid (T, N, T_f)
    the ground truth in each agent's frame, known only after the episode. The lanes the
    observation held, for the lane refinement in hindsight, once per episode: lanes (U, N_w, 3) the
    episode's distinct centreline polylines (world x, y and lane heading of each waypoint),
    lanes_valid (U, N_w) which waypoints exist, and lane_index (T, L) which of them filled each of
    a step's L polyline slots (-1: an empty slot). A road's polylines are few and the same from
    step to step, so this is a small fraction of one table per step (`step_lanes` gives those).
    """

    z: NDArray[np.float32]
    ids: NDArray[np.int64]
    ego_plan: NDArray[np.float32]
    anchor: NDArray[np.float32]
    pose: NDArray[np.float32]
    futures: NDArray[np.float32]
    future_valid: NDArray[np.bool_]
    lane_index: NDArray[np.int32]
    lanes: NDArray[np.float32]
    lanes_valid: NDArray[np.bool_]
    version: int
    scenario: str

    def __len__(self) -> int:
        return len(self.ids)

    def step_lanes(self) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
        """Each step's lane table, (T, L, N_w, 3) and (T, L, N_w): the polylines its slots name,
        zeros and invalid in an empty slot."""
        if len(self.lane_index) != len(self.ids):
            raise ValueError(f"lane_index has {len(self.lane_index)} steps, the episode {len(self.ids)}")
        w = self.lanes.shape[1]
        # an empty slot's -1 reads the empty polyline appended last
        lanes = np.concatenate([self.lanes, np.zeros((1, w, 3), np.float32)])
        valid = np.concatenate([self.lanes_valid, np.zeros((1, w), np.bool_)])
        return lanes[self.lane_index], valid[self.lane_index]

    def first_steps(self, steps: int) -> EpisodeBuffer:
        """The episode's first `steps` steps (copies), as if it had ended there (its lanes whole)."""
        cut = {f.name: getattr(self, f.name)[:steps].copy() for f in fields(self) if f.name in STEP_FIELDS}
        return EpisodeBuffer(
            **cut,
            lanes=self.lanes.copy(),
            lanes_valid=self.lanes_valid.copy(),
            version=self.version,
            scenario=self.scenario,
        )


STEP_FIELDS = ("z", "ids", "ego_plan", "anchor", "pose", "futures", "future_valid", "lane_index")
"""The episode buffer's fields with one row per step (the lanes have one per distinct polyline)."""
