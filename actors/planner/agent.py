"""The MCTS agent: plan on the current predicted beliefs, execute the first step of the best option.

Receding horizon: it re-plans every step. Root priors: `uniform`; `q`, the softmax of the
predictor's Q values (DQN guidance, paper eq. 8); `il`, from the predictor's ego trajectory:
Pr(a) is proportional to sum_m p_m exp(-d_am^2 / (2 sigma^2)), d_am the mean distance between
option a's rollout and ego mode m over the option's steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from actors.env import DrivingEnv, Scene
from actors.geometry import ReferencePath
from actors.planner.costs import EGO_SIZE, Obstacles, collision_risk, prepare_obstacles
from actors.planner.macro_actions import NUM_OPTIONS, OPTIONS, rollout
from actors.planner.mcts import MCTS, EgoState, PlanResult
from actors.planner.world_rules import assumed
from actors.predictors import Prediction
from common.config import PlannerConfig

F = NDArray[np.float64]
IL_SIGMA_M = 2.0
MAX_ACC = 3.0  # the largest option acceleration, for the reach filter


def q_prior(q_values: NDArray[np.float64], temperature: float = 1.0) -> NDArray[np.float64]:
    """Paper Eq. (9) with a temperature: Pr(a_i) = exp(Q(z^e, a_i) / tau) / sum_j exp(Q(z^e, a_j) / tau),
    the root's DQN prior (the paper's tau = 1)."""
    e = np.exp((q_values - q_values.max()) / temperature)
    return e / e.sum()


def entropy(p: NDArray[np.float64]) -> float:
    """-sum p log p (nats) of a root prior: log 11 = 2.40 for the uniform one, 0 for a certain one."""
    q = p[p > 0]
    return float(-(q * np.log(q)).sum())


def il_prior(scene: Scene, pred: Prediction, cfg: PlannerConfig, dt: float) -> NDArray[np.float64]:
    if pred.ego_traj is None or pred.ego_probs is None:
        raise ValueError("the 'il' prior needs a predictor with an ego (imitation) head")
    k = NUM_OPTIONS
    seg = rollout(scene.path, scene.s, scene.l, scene.speed, OPTIONS, cfg.option_length, dt)
    ego = np.stack([seg.x, seg.y], axis=-1)  # (K, T_o, 2)
    target = pred.ego_traj[:, : cfg.option_length]  # (M, T_o, 2)
    d = np.linalg.norm(ego[:, None] - target[None], axis=-1).mean(-1)  # (K, M)
    score = (pred.ego_probs[None, :] * np.exp(-(d**2) / (2 * IL_SIGMA_M**2))).sum(-1)
    return score / score.sum() if score.sum() > 0 else np.full(k, 1.0 / k)


def root_prior(
    scene: Scene, pred: Prediction, cfg: PlannerConfig, dt: float, temperature: float = 1.0
) -> NDArray[np.float64] | None:
    """The root's prior (None: uniform); `temperature`: tau of the DQN prior."""
    if cfg.prior == "uniform":
        return None
    if cfg.prior == "q":
        if pred.q_values is None:
            raise ValueError("planner.prior 'q' needs a predictor with a Q network (a checkpoint)")
        return q_prior(pred.q_values, temperature)
    return il_prior(scene, pred, cfg, dt)


def first_node_risk(path: ReferencePath, ego: EgoState, obstacles: Obstacles, cfg: PlannerConfig, dt: float) -> F:
    """Eq. (7) over the first T_o steps of each of the 11 options and, last, of the emergency brake
    (12,), against the same beliefs the search read."""
    first = np.vstack([OPTIONS, [[-cfg.emergency_brake, 0.0]]])
    seg = rollout(path, ego.s, ego.l, ego.v, first, cfg.option_length, dt)
    return collision_risk(seg, 0, obstacles, EGO_SIZE, cfg.collision_ends)


def brakes(risk: F, cfg: PlannerConfig) -> bool:
    """The braking fallback: every option predicts a contact in its first node, and braking at
    `planner.emergency_brake` predicts less than the best of them."""
    return bool(cfg.emergency_brake > 0 and risk[:-1].min() > 0 and risk[-1] < risk[:-1].min())


class MCTSPolicy:
    name = "mcts"

    def __init__(self, cfg: PlannerConfig, dt: float, prior_temperature: float = 1.0) -> None:
        self.cfg, self.dt, self.prior_temperature = cfg, dt, prior_temperature
        self.planner = MCTS(cfg, dt)
        self.searched: PlanResult | None = None
        """The last decision's search (None for a decision that did not search)."""
        self.prior_entropy: float | None = None
        """The last plan's root prior entropy (read per decision by the evaluation)."""
        self.braking = False
        """Whether the last plan fell back to the emergency brake."""
        self.risk: float | None = None
        """The last plan's collision risk (Eq. 7) of the chosen first option (read like `prior_entropy`)."""

    def reset(self, env: DrivingEnv) -> None:
        self.clear_decision()

    def clear_decision(self) -> None:
        """Forget what the last decision reported (its prior entropy, risk, fallback), for a
        decision that does not search."""
        self.searched = None
        self.prior_entropy = None
        self.risk = None
        self.braking = False

    def plan(self, scene: Scene, pred: Prediction) -> PlanResult:
        horizon_s = self.cfg.horizon * self.dt
        reach = scene.speed * horizon_s + 0.5 * MAX_ACC * horizon_s**2 + 10.0
        traj, probs, follows = assumed(scene, pred, self.cfg)
        obstacles = prepare_obstacles(
            traj,
            probs,
            pred.sizes,
            self.cfg,
            scene.agents.pose[0, :2],
            reach,
            pred.heading,
            follows,
        )
        ego = EgoState(scene.s, scene.l, scene.speed, scene.acceleration)
        result = self.planner.plan(
            scene.path, ego, obstacles, root_prior(scene, pred, self.cfg, self.dt, self.prior_temperature)
        )
        self.prior_entropy = entropy(result.prior)
        risk = first_node_risk(scene.path, ego, obstacles, self.cfg, self.dt)
        self.braking = brakes(risk, self.cfg)
        self.risk = float(risk[-1] if self.braking else risk[result.option])
        self.searched = result
        return result

    def select_action(self, obs: dict[str, NDArray[Any]], info: dict[str, Any]) -> NDArray[np.float32]:
        pred: Prediction | None = info.get("prediction")
        if pred is None:
            raise ValueError("the MCTS policy needs a predictor (--predictor log|route|cv|checkpoint)")
        return self.action(self.plan(info["scene"], pred).option)

    def action(self, option: int) -> NDArray[np.float32]:
        """The executed action of the last plan: its first option, or the emergency brake."""
        if self.braking:
            return np.array([-self.cfg.emergency_brake, 0.0], dtype=np.float32)
        return OPTIONS[option].astype(np.float32)
