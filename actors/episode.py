"""The episode loop: one policy, one scenario, per-step timing of decisions."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from actors.env import DrivingEnv
from actors.policies import Policy
from actors.predictors import Predictor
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
    predictions: list[PredictionRecord] = field(default_factory=list, repr=False)
    """Per step, when a predictor ran: what it predicted for the tracked agents."""
    hindsight: dict[str, NDArray[Any]] | None = field(default=None, repr=False)
    """The env's ground-truth futures of the tracked agents for every step."""
    influenced: list[int] = field(default_factory=list, repr=False)
    """Ids of the agents whose decisions read the ego during the episode (`actors.traffic`)."""

    def row(self) -> dict[str, Any]:
        d = {k: v for k, v in asdict(self).items() if k not in ("predictions", "hindsight", "influenced")}
        ms = d.pop("decision_ms")
        d["decision_ms_median"] = float(np.median(ms)) if ms else None
        return d


@dataclass
class PredictionRecord:
    ids: NDArray[np.int64]  # (A,)
    local: NDArray[np.float32]  # (A, M, T_f, 2) in each agent's frame
    world: NDArray[np.float32]  # (A, M, T_f, 2)
    logits: NDArray[np.float32]  # (A, M) log-probabilities


def run_episode(
    env: DrivingEnv,
    policy: Policy,
    scenario: Scenario,
    predictor: Predictor | None = None,
    on_step: Callable[[DrivingEnv, dict[str, Any]], None] | None = None,
) -> EpisodeResult:
    """One episode; a predictor, if given, runs before the policy each step (info["prediction"]).

    Decision time covers prediction and planning; `on_step(env, info)` (e.g. a renderer) sees each
    step after the decision and before the env moves, outside the timing.
    """
    obs, info = env.reset(options={"scenario": scenario})
    policy.reset(env)
    if predictor is not None:
        predictor.reset(env)
    total, dists, ms = 0.0, [], []
    records: list[PredictionRecord] = []
    while True:
        t0 = time.perf_counter()
        if predictor is not None:
            pred = predictor.predict(obs, info["scene"])
            info["prediction"] = pred
        action = policy.select_action(obs, info)
        ms.append((time.perf_counter() - t0) * 1e3)
        if predictor is not None:
            with np.errstate(divide="ignore"):
                logits = np.log(pred.probs)
            records.append(
                PredictionRecord(
                    pred.ids, pred.local().astype(np.float32), pred.traj.astype(np.float32), logits.astype(np.float32)
                )
            )
        if on_step is not None:
            on_step(env, info)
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
        predictions=records,
        hindsight=info["hindsight"] if predictor is not None else None,
        influenced=sorted(env.sim.influenced_ids()),
    )
