"""What an actor sends for one episode, in the order the learner commits it.

Transition chunks of `distributed.chunk_size` as the episode runs, then the episode's prediction
buffer (the learner's commit point: the staged transitions enter replay, the update-to-data credit
is spent, the belief update runs, a weight version may be published), then its statistics. The
local runner and the Ray rollout actor both send through this; only `send` differs (a direct
call into `LearnerService.ingest`, or a Ray call to the learner actor).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from common.experience import EpisodeBuffer, Transitions


class EpisodeStream:
    def __init__(self, chunk_size: int, send: Callable[[Any], None]) -> None:
        self.chunk_size, self.send = chunk_size, send
        self._chunk: list[Transitions] = []

    def transition(self, t: Transitions) -> None:
        self._chunk.append(t)
        if len(self._chunk) >= self.chunk_size:
            self._flush()

    def finish(self, buffer: EpisodeBuffer, stats: Callable[[], dict[str, float]]) -> None:
        """Send what is left, the buffer, and then the statistics `stats()` gives once those are sent."""
        self._flush()
        self.send(buffer)
        self.send(stats())

    def _flush(self) -> None:
        if self._chunk:
            self.send(Transitions.concat(self._chunk))
            self._chunk = []
