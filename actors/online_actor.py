"""The rollout actor of Algorithm 2: one environment, the learned agent with frozen weights.

`run_episode` plays one scenario epsilon-greedily and hands every transition to `on_transition`
as it happens (the local runner trains in between; the Ray actor batches them into chunks), and
returns the episode's prediction buffer with the ground truth filled in hindsight.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from actors.env import DrivingEnv
from actors.learned_agent import LearnedAgent
from actors.scenarios import Scenario
from common.config import Config
from common.experience import EpisodeBuffer, Transitions
from common.variants import Variant
from learner.models.networks import Networks


@dataclass
class EpisodeStats:
    scenario: str
    steps: int
    reward: float
    success: bool
    reason: str


class OnlineActor:
    def __init__(self, cfg: Config, variant: Variant, networks: Networks, seed: int, suite: str = "online") -> None:
        self.cfg = cfg
        self.env = DrivingEnv(cfg, suite)
        self.agent = LearnedAgent(cfg, variant, networks, seed)

    def update(self, weights: dict[str, torch.Tensor], version: int) -> bool:
        return self.agent.update(weights, version)

    @property
    def version(self) -> int:
        return self.agent.version

    # ---- Acme-style actor interface ----------------------------------------------------------
    def observe_first(self, scenario: Scenario, epsilon: float) -> None:
        """Start an episode: reset the env and the agent, predict on the first observation."""
        self.agent.epsilon = epsilon
        self._obs, self._info = self.env.reset(options={"scenario": scenario})
        self.agent.reset(self.env)
        self._info["prediction"] = self.agent.predict(self._obs, self._info["scene"])
        self._steps: list[dict[str, Any]] = []
        self._scenario = str(scenario)
        self._reward = 0.0

    def select_action(self) -> np.ndarray:
        return self.agent.select_action(self._obs, self._info)

    def observe(self, action: np.ndarray) -> tuple[Transitions, bool]:
        """Execute the action; return its transition (z^e, a, r, z^e', done, version) and whether the episode ended."""
        record = self.agent.last
        self._obs, reward, terminated, truncated, self._info = self.env.step(action)
        self._steps.append(record)
        self._info["prediction"] = self.agent.predict(self._obs, self._info["scene"])  # z^e of the next state
        self._reward += reward
        t = Transitions(
            z=record["z_ego"][None],
            action=np.array([record["option"]]),
            reward=np.array([reward], np.float32),
            z_next=self.agent.last["z_ego"][None],
            done=np.array([terminated]),
            version=np.array([self.agent.version]),
        )
        return t, bool(terminated or truncated)

    def episode_end(self) -> tuple[EpisodeStats, EpisodeBuffer]:
        """After the last `observe`: episode statistics and the prediction buffer, filled in hindsight."""
        reason = self._info["reason"]
        stats = EpisodeStats(self._scenario, len(self._steps), float(self._reward), reason == "arrived", reason)
        return stats, self._buffer(self._steps, self._info["hindsight"], self._scenario)

    def run_episode(
        self, scenario: Scenario, epsilon: float, on_transition: Callable[[Transitions], Any]
    ) -> tuple[EpisodeStats, EpisodeBuffer]:
        """observe_first, then select_action / observe until the episode ends."""
        self.observe_first(scenario, epsilon)
        done = False
        while not done:
            transition, done = self.observe(self.select_action())
            on_transition(transition)
        return self.episode_end()

    def _buffer(self, steps: list[dict[str, Any]], truth: dict[str, Any], scenario: str) -> EpisodeBuffer:
        o, m = self.cfg.observation, self.cfg.model
        t, n = len(steps), o.num_tracked
        z = np.zeros((t, n, m.hidden_dim), np.float32)
        ids = np.full((t, n), -1, np.int64)
        plan = np.zeros((t, n, m.ego_plan_steps, 3), np.float32)
        speed = np.zeros((t, n), np.float32)
        for k, rec in enumerate(steps):
            a = len(rec["ids"])
            z[k, :a], ids[k, :a], plan[k, :a], speed[k, :a] = rec["z"], rec["ids"], rec["plan"], rec["speed"]
        if not np.array_equal(truth["ids"][:t], ids):
            raise RuntimeError("tracked ids in the prediction buffer differ from the environment's hindsight ids")
        return EpisodeBuffer(
            z, ids, plan, speed, truth["futures"][:t], truth["valid"][:t], self.agent.version, scenario
        )
