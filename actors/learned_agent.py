"""The learned agent of Algorithm 1: encode, update beliefs, decode, prior from Q, plan (or explore).

It is a predictor and a policy at once, so the evaluation harness runs it like any other pair, and
the online actor wraps it to emit transitions and prediction buffers. Weights are frozen here;
`update` swaps in a newer version from the learner (and ignores older or equal ones).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from actors.env import DrivingEnv, Scene
from actors.geometry import to_local, wrap_angle
from actors.planner.agent import MCTSPolicy
from actors.planner.macro_actions import NUM_OPTIONS, OPTIONS, option_trajectory
from actors.planner.mcts import PlanResult
from actors.predictors import (
    ModelPredictor,
    Prediction,
    decode_prediction,
    encode_observation,
)
from common.config import Config
from common.variants import Variant
from learner.models.belief import BeliefTable, step_beliefs
from learner.models.networks import Networks


class BeliefTracker:
    """Beliefs (latents and frames) by agent id for one episode, stepped by `step_beliefs` (the
    learner's recurrence): b_0 = z_0, then f_rho; an agent out of view keeps its last belief."""

    def __init__(self) -> None:
        self.rows: dict[int, int] = {}
        self.table: BeliefTable | None = None

    def reset(self) -> None:
        self.rows.clear()
        self.table = None

    def update(
        self,
        net: Networks,
        ids: NDArray[np.int64],
        z: torch.Tensor,
        plan: torch.Tensor | None,
        heading: NDArray[np.float64],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The agents' beliefs b (n, D) and frames phi (n,) after observing them as z with headings."""
        rows = torch.tensor([self.rows.setdefault(int(i), len(self.rows)) for i in ids], dtype=torch.long)
        table = self.table if self.table is not None else BeliefTable.empty(0, z.shape[-1])
        x = net.belief_input(z, plan)
        # float32, as the episode buffer records poses for the learner's replay of this recurrence
        psi = torch.from_numpy(heading.astype(np.float32))
        b, phi, self.table = step_beliefs(net.belief_cell, table.grown(len(self.rows)), rows, z, x, psi)
        return b, phi

    def belief(self, agent_id: int) -> torch.Tensor | None:
        """The current belief of an agent seen this episode (None for one never seen)."""
        if self.table is None or agent_id not in self.rows:
            return None
        return self.table.beliefs[self.rows[agent_id]]


BRAKE_OPTION = int(np.argmin(OPTIONS[:, 0]))
"""The hardest-braking option: what an emergency brake is recorded as in a transition."""


def unpredicted(scene: Scene, rows: NDArray[np.intp], future_steps: int) -> Prediction:
    """The tracked agents with no modes: what an exploring decision, which reads no prediction, is
    given."""
    return Prediction.of_tracked(scene, rows, np.zeros((len(rows), 0, future_steps, 2)), np.zeros((len(rows), 0)))


def plan_in_agent_frames(plan_world: NDArray[np.float64], poses: NDArray[np.float64]) -> NDArray[np.float32]:
    """The ego's planned (T_o, 3) world trajectory seen from each agent's current pose: (N, T_o, 3)."""
    xy = to_local(plan_world[None, :, :2], poses[:, None, :])
    h = wrap_angle(plan_world[None, :, 2] - poses[:, None, 2])
    return np.concatenate([xy, h[..., None]], axis=-1).astype(np.float32)


class LearnedAgent:
    name = "learned"

    def __init__(
        self, cfg: Config, variant: Variant, networks: Networks, seed: int = 0, offline: Networks | None = None
    ) -> None:
        """`offline`: an offline model (f_theta + f_phi) a belief variant is compared with; it
        predicts every step too (`Prediction.offline`), so both models are measured on the scenes
        one policy drives into."""
        self.cfg, self.variant = cfg, variant
        self.offline = ModelPredictor(offline) if offline is not None and variant.belief != "offline" else None
        self.net = networks.eval().requires_grad_(False)
        planner = dataclasses.replace(cfg.planner, prior=variant.prior)
        self.planner = MCTSPolicy(planner, cfg.scenario.dt, cfg.model.prior_temperature)
        self.tracker = BeliefTracker()
        self.rng = np.random.default_rng(seed)
        self.epsilon = 0.0
        self.version = 0
        self._prev_plan: NDArray[np.float64] | None = None
        self._explore = False
        self.last: dict[str, Any] = {}

    # ---- Acme-style interface ----------------------------------------------------------------
    def update(self, weights: dict[str, torch.Tensor], version: int) -> bool:
        """Load newer weights; returns whether anything changed."""
        if version <= self.version:
            return False
        self.net.load_weights(weights)
        self.version = version
        return True

    @property
    def prior_entropy(self) -> float | None:
        """The root prior's entropy of this decision's search (None without one)."""
        return self.planner.prior_entropy

    @property
    def searched(self) -> PlanResult | None:
        """This decision's search (None for an exploring or Q-greedy decision)."""
        return self.planner.searched

    @property
    def risk(self) -> float | None:
        """The chosen option's collision risk in this decision's search (None without one)."""
        return self.planner.risk

    def reset(self, env: DrivingEnv) -> None:
        self.tracker.reset()
        if self.offline is not None:
            self.offline.reset(env)
        self._prev_plan = None
        self.last = {}

    @torch.inference_mode()
    def predict(self, obs: dict[str, NDArray[Any]], scene: Scene) -> Prediction:
        rows, ctx, anchor = encode_observation(self.net, obs)
        z = ctx.z
        poses = scene.agents.pose[rows]
        ids = scene.agents.ids[rows]
        t_o = self.cfg.model.ego_plan_steps
        if self._prev_plan is None:
            plan = np.zeros((len(rows), t_o, 3), dtype=np.float32)
        else:
            plan = plan_in_agent_frames(self._prev_plan, poses)
        z_tr = z[0, rows]
        frame: torch.Tensor | None = None
        if self.variant.belief == "offline":
            latent = z_tr
        else:
            ego_input = torch.from_numpy(plan) if self.variant.belief == "online_ego" else None
            latent, frame = self.tracker.update(self.net, ids, z_tr, ego_input, poses[:, 2])
        # the exploration coin of the coming decision, drawn before decoding: an exploring decision
        # reads no prediction, so its decoder pass is skipped (most of the early online steps)
        self._explore = bool(self.epsilon > 0.0 and self.rng.random() < self.epsilon)
        if self._explore:
            pred = unpredicted(scene, rows, self.cfg.observation.future_steps)
        else:
            pred = decode_prediction(
                self.net, z[0], latent, anchor, rows, scene, ctx, ego_head=self.variant.prior == "il", frame=frame
            )
        if self.offline is not None:
            t0 = time.perf_counter()
            pred.offline = self.offline.predict(obs, scene)
            pred.offline_ms = (time.perf_counter() - t0) * 1e3
        self.last = {
            "z_ego": z[0, 0].numpy().copy(),
            "z": z_tr.numpy().copy(),
            "ids": ids.copy(),
            "plan": plan,
            "poses": poses,
            "anchor": anchor[rows].numpy().copy(),
            "q": pred.q_values,
        }
        return pred

    def select_action(self, obs: dict[str, NDArray[Any]], info: dict[str, Any]) -> NDArray[np.float32]:
        """Epsilon-greedy: a random option with probability epsilon (the coin `predict` drew for
        this observation), else MCTS (or argmax Q)."""
        scene: Scene = info["scene"]
        pred: Prediction = info["prediction"]
        self.planner.clear_decision()
        if self._explore:
            option = int(self.rng.integers(NUM_OPTIONS))
        elif not self.variant.search:
            assert self.last["q"] is not None
            option = int(np.argmax(self.last["q"]))
        else:
            option = self.planner.plan(scene, pred).option
            if self.planner.braking:
                # learned from as the hardest of the 11 options, the nearest one a Q value has
                option = BRAKE_OPTION
        self.last["option"] = option
        self._prev_plan = option_trajectory(
            scene.path, scene.s, scene.l, scene.speed, option, self.cfg.model.ego_plan_steps, scene.dt
        )
        return self.planner.action(option)
