"""Per-scenario derived data cached on disk: one small .npz per scenario, keyed by the scenario config.

The directory name carries the kind, its version and a digest of every `ScenarioConfig` field but
`cache_dir` (the traffic mode included), so entries computed under another config or an older
behaviour are never read. An unreadable entry is recomputed, not fatal: it is derived data.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import zipfile
from abc import ABC, abstractmethod
from functools import partial
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from actors.scenarios import Scenario
from actors.simulator import Simulator
from common.config import ScenarioConfig
from common.files import write_atomically

log = logging.getLogger(__name__)
T = TypeVar("T")


class ScenarioCache(ABC, Generic[T]):
    kind: ClassVar[str]
    version: ClassVar[int]
    """Bump when what `compute` returns changes: old entries are then ignored."""

    def __init__(self, cfg: ScenarioConfig, sim: Simulator | None = None) -> None:
        self.cfg = cfg
        self.sim = sim or Simulator(cfg)
        keyed = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "cache_dir"}
        digest = hashlib.sha256(json.dumps(keyed, sort_keys=True).encode()).hexdigest()[:12]
        self.dir = Path(cfg.cache_dir) / f"{self.kind}-v{self.version}-{digest}"
        self._memo: dict[Scenario, T] = {}

    @abstractmethod
    def compute(self, scenario: Scenario) -> T: ...

    @abstractmethod
    def encode(self, value: T) -> dict[str, NDArray[Any]]: ...

    @abstractmethod
    def decode(self, arrays: Any) -> T: ...

    def path(self, scenario: Scenario) -> Path:
        return self.dir / f"{scenario.template}-{scenario.seed}.npz"

    def get(self, scenario: Scenario) -> T:
        if scenario in self._memo:
            return self._memo[scenario]
        f = self.path(scenario)
        result: T | None = None
        if f.is_file():
            try:
                with np.load(f) as z:
                    result = self.decode(z)
            except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
                log.warning("%s cache entry %s is unreadable (%s); recomputing", self.kind, f, exc)
        if result is None:
            result = self.compute(scenario)
            self.dir.mkdir(parents=True, exist_ok=True)
            write_atomically(f, partial(np.savez, **self.encode(result)))  # type: ignore[arg-type]
        self._memo[scenario] = result
        return result
