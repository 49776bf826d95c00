"""The episode loop, the only one: one policy (and optional predictor) on one scenario.

`play` yields one `StepRecord` per decision; what differs between its users is what they do with
them. `run_episode` turns them into an evaluation's `EpisodeResult` (task metrics, decision times,
predictions, hindsight); `actors.online_actor.OnlineActor` into transitions and the episode's
prediction buffer, for the local runner and the Ray rollout actor alike.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from actors.env import DrivingEnv
from actors.manoeuvres import Reaction, reactions
from actors.policies import Policy
from actors.predictors import Prediction, Predictor
from actors.scenarios import Scenario

PER_STEP = ("predictions", "offline_predictions", "hindsight", "influenced", "reactions", "offline_reactions")
"""Fields an episode's report row leaves out."""
RISK_DECISIONS = 5
"""Decisions before a failure whose planner risk an episode's row reports."""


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
    offline_predictions: list[PredictionRecord] = field(default_factory=list, repr=False)
    """Per step, when a belief model compared: what the offline model predicted for the same agents."""
    hindsight: dict[str, NDArray[Any]] | None = field(default=None, repr=False)
    """The env's ground-truth futures of the tracked agents for every step."""
    influenced: list[int] = field(default_factory=list, repr=False)
    """Ids of the agents whose decisions read the ego during the episode (`actors.traffic`)."""
    prior_entropy: list[float] = field(default_factory=list, repr=False)
    """Per searched decision, the root prior's entropy (nats), for policies that report one."""
    failure: str | None = None
    """The failure's class (`actors.failures.CLASSES`); None for a success."""
    failure_other: int | None = None
    """The id of the vehicle a collision was with."""
    failure_other_influenced: bool | None = None
    """Whether that vehicle had read the ego."""
    risk: list[float] = field(default_factory=list, repr=False)
    """Per searched decision, the planner's collision risk of the option it chose."""
    reactions: list[Reaction] = field(default_factory=list, repr=False)
    """When a predictor ran: how fast it predicted each manoeuvre the others started (`actors.manoeuvres`)."""
    offline_reactions: list[Reaction] = field(default_factory=list, repr=False)
    """The same for the compared offline model's predictions."""

    def row(self) -> dict[str, Any]:
        d = {k: v for k, v in asdict(self).items() if k not in PER_STEP}
        ms = d.pop("decision_ms")
        d["decision_ms_median"] = float(np.median(ms)) if ms else None
        entropies = d.pop("prior_entropy")
        d["prior_entropy"] = float(np.mean(entropies)) if entropies else None
        # what the planner believed of its chosen options just before a failure
        risk = d.pop("risk")
        d["failure_risk"] = [round(r, 3) for r in risk[-RISK_DECISIONS:]] if self.failure and risk else None
        return d


@dataclass
class PredictionRecord:
    ids: NDArray[np.int64]  # (A,)
    local: NDArray[np.float32]  # (A, M, T_f, 2) in each agent's frame
    world: NDArray[np.float32]  # (A, M, T_f, 2)
    logits: NDArray[np.float32]  # (A, M) log-probabilities

    @classmethod
    def of(cls, pred: Prediction) -> PredictionRecord:
        with np.errstate(divide="ignore"):
            logits = np.log(pred.probs)
        local = pred.local().astype(np.float32)
        return cls(pred.ids, local, pred.traj.astype(np.float32), logits.astype(np.float32))


@dataclass
class StepRecord:
    """One decision and what the environment answered."""

    obs: dict[str, NDArray[Any]]
    info: dict[str, Any]
    """Before the step; `info["prediction"]` when a predictor ran."""
    action: NDArray[np.float32]
    decision_ms: float
    """Prediction and action selection."""
    decided: Any
    """What `on_decision` returned."""
    reward: float
    terminated: bool
    truncated: bool
    next_info: dict[str, Any]
    """After the step; `next_info["prediction"]` when the next observation was predicted."""


def _predict(predictor: Predictor | None, obs: dict[str, NDArray[Any]], info: dict[str, Any]) -> float:
    if predictor is None:
        return 0.0
    t0 = time.perf_counter()
    info["prediction"] = pred = predictor.predict(obs, info["scene"])
    return (time.perf_counter() - t0) * 1e3 - pred.offline_ms


def play(
    env: DrivingEnv,
    policy: Policy,
    scenario: Scenario,
    predictor: Predictor | None = None,
    before_decision: Callable[[], None] | None = None,
    on_decision: Callable[[DrivingEnv, dict[str, Any]], Any] = lambda env, info: None,
    predict_last: bool = False,
) -> Iterator[StepRecord]:
    """Reset, then per step: predict (if a predictor is given), `before_decision()`, select the
    action, `on_decision(env, info)` (its value is kept in the record; a renderer draws here), step
    the environment, predict the new observation, yield. The final observation is predicted only
    with `predict_last` (a learner needs its latent as the last transition's next state)."""
    obs, info = env.reset(options={"scenario": scenario})
    policy.reset(env)
    if predictor is not None:
        predictor.reset(env)
    predict_ms = _predict(predictor, obs, info)
    while True:
        if before_decision is not None:
            before_decision()
        t0 = time.perf_counter()
        action = policy.select_action(obs, info)
        ms = predict_ms + (time.perf_counter() - t0) * 1e3
        decided = on_decision(env, info)
        next_obs, reward, terminated, truncated, next_info = env.step(action)
        done = terminated or truncated
        predict_ms = _predict(predictor, next_obs, next_info) if predict_last or not done else 0.0
        yield StepRecord(obs, info, action, ms, decided, float(reward), terminated, truncated, next_info)
        if done:
            return
        obs, info = next_obs, next_info


def run_episode(
    env: DrivingEnv,
    policy: Policy,
    scenario: Scenario,
    predictor: Predictor | None = None,
    on_step: Callable[[DrivingEnv, dict[str, Any]], None] | None = None,
) -> EpisodeResult:
    """One evaluation episode; a predictor, if given, runs before the policy each step
    (info["prediction"]). Decision time covers prediction and planning; `on_step(env, info)` (e.g.
    a renderer) sees each step after the decision and before the env moves, outside the timing."""
    total, dists, ms, entropies, risks = 0.0, [], [], [], []
    records: list[PredictionRecord] = []
    offline: list[PredictionRecord] = []
    last: StepRecord | None = None
    hook = on_step if on_step is not None else (lambda env, info: None)
    for last in play(env, policy, scenario, predictor, on_decision=hook):
        ms.append(last.decision_ms)
        # a search policy reports its root prior's entropy as `prior_entropy` (None when it did not search)
        h = getattr(policy, "prior_entropy", None)
        if h is not None:
            entropies.append(h)
        risk = getattr(policy, "risk", None)
        if risk is not None:
            risks.append(risk)
        if predictor is not None:
            pred: Prediction = last.info["prediction"]
            records.append(PredictionRecord.of(pred))
            if pred.offline is not None:
                offline.append(PredictionRecord.of(pred.offline))
        total += last.reward
        dists.append(last.next_info["r_expert"])
    assert last is not None, "an episode has at least one step"
    info = last.next_info
    reason = info["reason"]
    failure = env.failure(reason)
    found = env.manoeuvres() if predictor is not None else []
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
        offline_predictions=offline,
        hindsight=info["hindsight"] if predictor is not None else None,
        influenced=sorted(env.sim.influenced_ids()),
        prior_entropy=entropies,
        failure=failure.kind if failure else None,
        failure_other=failure.other if failure else None,
        failure_other_influenced=failure.other_influenced if failure else None,
        risk=risks,
        reactions=reactions(found, records),
        offline_reactions=reactions(found, offline) if offline else [],
    )
