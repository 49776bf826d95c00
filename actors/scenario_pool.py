"""Where online training draws its scenarios from."""

from __future__ import annotations

import numpy as np

from actors.expert import ExpertCache
from actors.scenarios import Scenario, Suite


class ScenarioPool:
    """The first `size` candidates of a suite, drawn uniformly; the expert filter runs on demand.

    Checking admission lazily (cached on disk) keeps start-up instant instead of running the
    expert on the whole pool first.
    """

    MAX_DRAWS = 1000

    def __init__(self, suite: Suite, size: int, cache: ExpertCache) -> None:
        self.suite, self.size, self.cache = suite, min(size, suite.size), cache

    def draw(self, rng: np.random.Generator) -> Scenario:
        for _ in range(self.MAX_DRAWS):
            candidate = self.suite.candidate(int(rng.integers(self.size)))
            if self.cache.admits(candidate):
                return candidate
        raise RuntimeError(f"no admissible scenario among the first {self.size} of suite '{self.suite.name}'")
