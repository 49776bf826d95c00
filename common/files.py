"""File helpers shared by writers and readers: checksums and the offline dataset's format contract."""

from __future__ import annotations

import hashlib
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


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
