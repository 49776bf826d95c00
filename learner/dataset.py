"""Reads the offline dataset that `actors.dataset` writes: manifest, checksummed shards, episode split."""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from common.files import DATASET_FORMAT_VERSION as FORMAT_VERSION
from common.files import sha256
from learner.models.networks import relative_poses_torch


class DatasetError(RuntimeError):
    """A dataset file is missing, corrupt or does not match its manifest; the message names it."""


class OfflineDataset:
    def __init__(self, root: Path) -> None:
        manifest = root / "manifest.json"
        if not manifest.is_file():
            raise DatasetError(f"{root}: no manifest.json (not a dataset directory)")
        meta = json.loads(manifest.read_text())
        if meta.get("format_version") != FORMAT_VERSION:
            raise DatasetError(
                f"{manifest}: format version {meta.get('format_version')}, this code reads {FORMAT_VERSION}"
            )
        self.meta = meta
        parts: dict[str, list[NDArray[np.generic]]] = {k: [] for k in meta["fields"]}
        for shard in meta["shards"]:
            path = root / shard["file"]
            if not path.is_file():
                raise DatasetError(f"shard {path} is missing")
            if sha256(path) != shard["sha256"]:
                raise DatasetError(f"shard {path} is corrupt (checksum does not match the manifest)")
            try:
                with np.load(path) as z:
                    for k, spec in meta["fields"].items():
                        arr = z[k]
                        if list(arr.shape[1:]) != spec["shape"] or str(arr.dtype) != spec["dtype"]:
                            raise DatasetError(
                                f"shard {path}: field '{k}' is {arr.dtype}{list(arr.shape[1:])}, manifest says {spec}"
                            )
                        parts[k].append(arr)
            except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
                raise DatasetError(f"shard {path} is unreadable: {exc}") from exc
        self.data = {k: np.concatenate(v) for k, v in parts.items()}

    def __len__(self) -> int:
        return len(self.data["agents"])

    def split(self, val_fraction: float, seed: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Train/validation sample indices, split by whole episodes."""
        episodes = np.unique(self.data["episode"])
        rng = np.random.default_rng(seed)
        n_val = int(round(len(episodes) * val_fraction))
        if val_fraction > 0 and len(episodes) > 1:
            n_val = min(max(n_val, 1), len(episodes) - 1)  # never an empty split
        val_eps = rng.choice(episodes, size=n_val, replace=False) if n_val else np.array([], dtype=episodes.dtype)
        is_val = np.isin(self.data["episode"], val_eps)
        return np.flatnonzero(~is_val), np.flatnonzero(is_val)

    def batch(self, index: NDArray[np.intp]) -> dict[str, Tensor]:
        d = self.data
        out = {
            "agents": torch.from_numpy(d["agents"][index]),
            "agents_mask": torch.from_numpy(d["agents_mask"][index].astype(bool)),
            "polylines": torch.from_numpy(d["polylines"][index]),
            "polylines_mask": torch.from_numpy(d["polylines_mask"][index].astype(bool)),
            "futures": torch.from_numpy(d["futures"][index]),
            "futures_valid": torch.from_numpy(d["futures_valid"][index]),
        }
        out["rel_pose"] = relative_poses_torch(torch.from_numpy(d["token_pose"][index].astype(np.float32)))
        return out

    def batches(
        self, index: NDArray[np.intp], size: int, rng: np.random.Generator | None
    ) -> Iterator[dict[str, Tensor]]:
        order = rng.permutation(index) if rng is not None else index
        for i in range(0, len(order), size):
            yield self.batch(np.sort(order[i : i + size]))
