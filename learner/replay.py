"""What the learner replays: a ring buffer of transitions and the latest episode prediction
buffers, each saved and restored whole with a checkpoint."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from common.experience import EpisodeBuffer, Transitions


class ReplayBuffer:
    """A ring buffer of transitions (latent states), columnar; saved and restored whole."""

    FIELDS = ("z", "action", "reward", "z_next", "done", "version")

    def __init__(self, capacity: int, dim: int) -> None:
        self.capacity = capacity
        self.z = np.zeros((capacity, dim), np.float32)
        self.z_next = np.zeros((capacity, dim), np.float32)
        self.action = np.zeros(capacity, np.int64)
        self.reward = np.zeros(capacity, np.float32)
        self.done = np.zeros(capacity, np.bool_)
        self.version = np.zeros(capacity, np.int64)
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, t: Transitions) -> None:
        n = len(t)
        if n > self.capacity:
            t = Transitions(*(getattr(t, f)[-self.capacity :] for f in self.FIELDS))
            n = self.capacity
        idx = (self.ptr + np.arange(n)) % self.capacity
        for f in self.FIELDS:
            getattr(self, f)[idx] = getattr(t, f)
        self.ptr = int((self.ptr + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, Tensor]:
        idx = rng.integers(self.size, size=batch)
        return {f: torch.from_numpy(getattr(self, f)[idx]) for f in self.FIELDS}

    def state_dict(self) -> dict[str, Any]:
        arrays = {f: torch.from_numpy(getattr(self, f)[: self.size].copy()) for f in self.FIELDS}
        return {"arrays": arrays, "ptr": self.ptr, "size": self.size, "capacity": self.capacity}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"replay capacity {state['capacity']} in the checkpoint, {self.capacity} in the config")
        for f in self.FIELDS:
            getattr(self, f)[: state["size"]] = state["arrays"][f].numpy()
        self.ptr, self.size = int(state["ptr"]), int(state["size"])


class EpisodeReplay:
    """The most recent episode prediction buffers, replayed beside each new one in the belief update."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.items: list[EpisodeBuffer] = []

    def __len__(self) -> int:
        return len(self.items)

    def add(self, ep: EpisodeBuffer) -> None:
        if self.capacity > 0:
            self.items = [*self.items, ep][-self.capacity :]

    def sample(self, n: int, rng: np.random.Generator) -> list[EpisodeBuffer]:
        """Up to n distinct stored episodes."""
        k = min(n, len(self.items))
        return [self.items[i] for i in rng.choice(len(self.items), size=k, replace=False)] if k > 0 else []

    def state_dict(self) -> dict[str, Any]:
        return {"capacity": self.capacity, "items": [episode_state(ep) for ep in self.items]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.items = [episode_from_state(s) for s in state["items"]][-self.capacity :] if self.capacity else []


def episode_state(ep: EpisodeBuffer) -> dict[str, Any]:
    """An episode buffer as tensors and plain values (what a weights-only checkpoint may hold)."""
    out: dict[str, Any] = {}
    for f in fields(ep):
        v = getattr(ep, f.name)
        out[f.name] = torch.from_numpy(v.copy()) if isinstance(v, np.ndarray) else v
    return out


EPISODE_FIELDS_ADDED = {
    "pose": "the agents' poses",
    "anchor": "the agents' anchor points instead of their speeds",
    "lanes": "each step's lanes, for the lane refinement",
    "lanes_valid": "each step's lanes, for the lane refinement",
    "lane_index": "each step's lanes, for the lane refinement",
}
"""Episode buffer fields older releases did not save, and what they hold, for the message that refuses them."""


def compact_lanes(
    lanes: NDArray[np.float32], valid: NDArray[np.bool_]
) -> tuple[NDArray[np.int32], NDArray[np.float32], NDArray[np.bool_]]:
    """One lane table per step, (T, L, N_w, 3) and (T, L, N_w), as `EpisodeBuffer` holds lanes:
    (lane_index, distinct polylines, their validity). A slot with no valid waypoint becomes -1; the
    others keep their values bit for bit (how a release that saved one table per step is read)."""
    lanes, valid = np.asarray(lanes, dtype=np.float32), np.asarray(valid, dtype=np.bool_)
    t, n, w, _ = lanes.shape
    filled = valid.reshape(t * n, w).any(axis=1)
    rows = np.concatenate([lanes.reshape(t * n, w * 3).view(np.uint32), valid.reshape(t * n, w)], axis=1)
    distinct, inverse = np.unique(rows[filled], axis=0, return_inverse=True)
    index = np.full(t * n, -1, dtype=np.int32)
    index[filled] = inverse.reshape(-1)
    points = np.ascontiguousarray(distinct[:, : w * 3]).view(np.float32).reshape(-1, w, 3)
    return index.reshape(t, n), points, distinct[:, w * 3 :].astype(np.bool_)


def episode_from_state(state: dict[str, Any]) -> EpisodeBuffer:
    if "lane_index" not in state and {"lanes", "lanes_valid"} <= set(state) and state["lanes"].ndim == 4:
        state = dict(state)
        state["lane_index"], state["lanes"], state["lanes_valid"] = compact_lanes(state["lanes"], state["lanes_valid"])
    missing = {f.name for f in fields(EpisodeBuffer)} - set(state)
    if missing:
        why = "; ".join(f"{k}: {EPISODE_FIELDS_ADDED.get(k, 'a field this code needs')}" for k in sorted(missing))
        raise ValueError(
            f"a replayed episode lacks {sorted(missing)} ({why}): the run was saved by an older release; "
            "start a new run instead of resuming this one"
        )
    values: dict[str, Any] = {k: v.numpy() if isinstance(v, Tensor) else v for k, v in state.items()}
    return EpisodeBuffer(**values)
