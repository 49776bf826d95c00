"""The episode loop: one policy, one scenario, per-step timing of decisions."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from actors.env import DrivingEnv
from actors.policies import Policy
from actors.scenarios import Scenario


@dataclass
class EpisodeResult:
    scenario: str
    template: str
    seed: int
    reason: str
    success: bool
    steps: int
    reward: float
    log_divergence: float
    """Mean distance (m) between ego and expert at the same step."""
    decision_ms: list[float] = field(default_factory=list)

    def row(self) -> dict[str, Any]:
        d = asdict(self)
        ms = d.pop("decision_ms")
        d["decision_ms_median"] = float(np.median(ms)) if ms else None
        return d


def run_episode(env: DrivingEnv, policy: Policy, scenario: Scenario) -> EpisodeResult:
    obs, info = env.reset(options={"scenario": scenario})
    policy.reset(env)
    total, dists, ms = 0.0, [], []
    while True:
        t0 = time.perf_counter()
        action = policy.select_action(obs, info)
        ms.append((time.perf_counter() - t0) * 1e3)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        dists.append(info["r_expert"])
        if terminated or truncated:
            break
    reason = info["reason"]
    return EpisodeResult(
        scenario=str(scenario),
        template=scenario.template,
        seed=scenario.seed,
        reason=reason,
        success=reason == "arrived",
        steps=info["step"],
        reward=total,
        log_divergence=float(np.mean(dists)),
        decision_ms=ms,
    )
