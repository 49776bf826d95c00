"""The rollout actor of Algorithm 2: one environment, the learned agent with frozen weights.

`run_episode` plays one scenario epsilon-greedily through the one episode loop
(`actors.episode.play`), hands every transition to `on_transition` as it happens (both runners
stream them to the learner in chunks), and returns the episode's prediction buffer with the
ground truth filled in hindsight.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from actors.env import DrivingEnv
from actors.episode import play
from actors.expert import ExpertCache
from actors.learned_agent import LearnedAgent
from actors.scenarios import Scenario
from common.config import Config
from common.experience import EpisodeBuffer, Transitions
from common.variants import Variant
from learner.models.anchor import anchor_shape
from learner.models.networks import Networks


@dataclass
class EpisodeStats:
    scenario: str
    steps: int
    reward: float
    success: bool
    reason: str


class OnlineActor:
    def __init__(
        self,
        cfg: Config,
        variant: Variant,
        networks: Networks,
        seed: int,
        suite: str = "online",
        expert_cache: ExpertCache | None = None,
    ) -> None:
        self.cfg = cfg
        self.env = DrivingEnv(cfg, suite, expert_cache)
        self.agent = LearnedAgent(cfg, variant, networks, seed)

    def update(self, weights: dict[str, torch.Tensor], version: int) -> bool:
        return self.agent.update(weights, version)

    @property
    def version(self) -> int:
        return self.agent.version

    def run_episode(
        self,
        scenario: Scenario,
        epsilon: float,
        on_transition: Callable[[Transitions], Any],
        before_decision: Callable[[], None] | None = None,
    ) -> tuple[EpisodeStats, EpisodeBuffer]:
        """One episode; `before_decision()` runs before every decision (a Ray actor pulls newer
        weights there). The agent predicts and acts; each step's transition is (z^e, a, r, z^e',
        done, version), z^e' from the prediction of the next observation."""
        self.agent.epsilon = epsilon
        agent = self.agent
        steps: list[dict[str, Any]] = []
        total, last = 0.0, None

        def decided(env: DrivingEnv, info: dict[str, Any]) -> dict[str, Any]:
            return agent.last  # the decision's latents and option

        for last in play(self.env, agent, scenario, agent, before_decision, decided, predict_last=True):
            record = last.decided
            steps.append(record)
            total += last.reward
            on_transition(
                Transitions(
                    z=record["z_ego"][None],
                    action=np.array([record["option"]]),
                    reward=np.array([last.reward * self.cfg.training.reward_scale], np.float32),
                    z_next=agent.last["z_ego"][None],
                    done=np.array([last.terminated]),
                    version=np.array([agent.version]),
                )
            )
        assert last is not None, "an episode has at least one step"
        reason = last.next_info["reason"]
        stats = EpisodeStats(str(scenario), len(steps), total, reason == "arrived", reason)
        buffer = prediction_buffer(self.cfg, steps, last.next_info["hindsight"], str(scenario), agent.version)
        return stats, buffer


def prediction_buffer(
    cfg: Config, steps: list[dict[str, Any]], truth: dict[str, Any], scenario: str, version: int
) -> EpisodeBuffer:
    """An episode's prediction buffer from the learned agent's per-decision records (`LearnedAgent.last`:
    tracked latents, ids, ego plans, anchors) and the environment's hindsight (futures, lanes)."""
    o, m = cfg.observation, cfg.model
    t, n = len(steps), o.num_tracked
    z = np.zeros((t, n, m.hidden_dim), np.float32)
    ids = np.full((t, n), -1, np.int64)
    plan = np.zeros((t, n, m.ego_plan_steps, 3), np.float32)
    anchor = np.zeros((t, n, *anchor_shape(cfg), 2), np.float32)
    pose = np.zeros((t, n, 3), np.float32)
    for k, rec in enumerate(steps):
        a = len(rec["ids"])
        z[k, :a], ids[k, :a], plan[k, :a], anchor[k, :a] = rec["z"], rec["ids"], rec["plan"], rec["anchor"]
        pose[k, :a] = rec["poses"]
    if not np.array_equal(truth["ids"][:t], ids):
        raise RuntimeError("tracked ids in the prediction buffer differ from the environment's hindsight ids")
    futures, valid = truth["futures"][:t], truth["valid"][:t]
    lanes = (truth["lane_index"][:t], truth["lanes"], truth["lanes_valid"])
    return EpisodeBuffer(z, ids, plan, anchor, pose, futures, valid, *lanes, version, scenario)
