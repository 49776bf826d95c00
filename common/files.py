"""File helpers shared by writers and readers: atomic replacement, checksums and the offline
dataset's format contract."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path

DATASET_FORMAT_VERSION = 1
DATASET_SAMPLE_KEYS = (
    "agents",
    "agents_mask",
    "polylines",
    "polylines_mask",
    "token_pose",
    "futures",
    "futures_valid",
)


def write_atomically(path: Path, write: Callable[[Path], object]) -> None:
    """`write(tmp)` into a temporary file beside `path`, then rename it onto `path`: a reader sees
    the old file or the new one, never half of one. The name is per process (several writers may
    share a folder) and ends in `path`'s suffix (numpy's savez would add one otherwise)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp{path.suffix}")
    write(tmp)
    os.replace(tmp, path)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
