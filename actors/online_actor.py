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

    def run_episode(
        self, scenario: Scenario, epsilon: float, on_transition: Callable[[Transitions], Any]
    ) -> tuple[EpisodeStats, EpisodeBuffer]:
        agent, env = self.agent, self.env
        agent.epsilon = epsilon
        obs, info = env.reset(options={"scenario": scenario})
        agent.reset(env)
        info["prediction"] = agent.predict(obs, info["scene"])
        steps: list[dict[str, Any]] = []
        total = 0.0
        while True:
            action = agent.select_action(obs, info)
            record = agent.last
            obs, reward, terminated, truncated, info = env.step(action)
            total += reward
            steps.append(record)
            info["prediction"] = agent.predict(obs, info["scene"])  # also gives z^e of the next state
            on_transition(
                Transitions(
                    z=record["z_ego"][None],
                    action=np.array([record["option"]]),
                    reward=np.array([reward], np.float32),
                    z_next=agent.last["z_ego"][None],
                    done=np.array([terminated]),
                    version=np.array([agent.version]),
                )
            )
            if terminated or truncated:
                break
        reason = info["reason"]
        stats = EpisodeStats(str(scenario), len(steps), total, reason == "arrived", reason)
        return stats, self._buffer(steps, info["hindsight"], str(scenario))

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
