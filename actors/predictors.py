"""Predictors: what the planner believes the tracked agents will do, as multi-modal trajectories.

- `log` (privileged): the scenario's log, the agents' ego-free roll-out. In `replay` traffic it is
  exact for every agent the ego has not influenced; one mode, probability 1.
- `route` (privileged): each vehicle's *true* route (a hidden intention) at its current speed.
- `cv`: constant velocity, one mode.
- `model`: the learned offline model (f_theta + f_phi), or the online belief model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from numpy.typing import NDArray

from actors.env import DrivingEnv, Scene
from actors.expert import privileged_futures
from actors.geometry import to_global, to_local
from actors.scenario_log import LogCache, ScenarioLog
from learner.models.belief import held_prediction
from learner.models.context import SceneContext
from learner.models.gmm import GMMOutput
from learner.models.networks import Networks, obs_to_batch

F = NDArray[np.float64]


@dataclass
class Prediction:
    ids: NDArray[np.int64]  # (A,) tracked agent ids
    traj: F  # (A, M, T_f, 2) world frame
    probs: F  # (A, M)
    sizes: F  # (A, 2) length, width
    heading: F  # (A,) current headings
    pose: F  # (A, 3) current poses (the frames of the agent-local predictions)
    q_values: F | None = None  # (11,) Q(z^e, .) when the predictor has a Q network
    ego_traj: F | None = None  # (M, T_f, 2) world frame, the IL head's ego prediction
    ego_probs: F | None = None
    offline: Prediction | None = None
    """An offline model's prediction of the same agents at the same step, when a belief model is
    compared with one (`LearnedAgent(offline=...)`)."""
    offline_ms: float = 0.0
    """What computing `offline` took: measurement only, so not part of the decision's time."""

    @classmethod
    def of_tracked(cls, scene: Scene, rows: NDArray[np.intp], traj: F, probs: F, **extra: Any) -> Prediction:
        """The prediction `traj` (A, M, T_f, 2), `probs` (A, M) of the agents at `rows` of `scene`
        (ids, sizes and current poses read from it); `extra`: the optional fields."""
        pose = scene.agents.pose[rows]
        return cls(scene.agents.ids[rows], traj, probs, scene.agents.size[rows], pose[:, 2], pose, **extra)

    def local(self) -> F:
        """Predictions in each agent's frame at the current step (for metrics)."""
        return to_local(self.traj, self.pose[:, None, None, :])


class Predictor(Protocol):
    name: str

    def reset(self, env: DrivingEnv) -> None: ...

    def predict(self, obs: dict[str, NDArray[Any]], scene: Scene) -> Prediction: ...


def tracked_rows(obs: dict[str, NDArray[Any]]) -> NDArray[np.intp]:
    """Token indices of the tracked agents (also their rows in `Scene.agents`)."""
    t = obs["tracked"]
    return t[t >= 0].astype(np.intp)


def _times(steps: int, dt: float) -> F:
    return dt * np.arange(1, steps + 1, dtype=np.float64)


def constant_velocity(pose: F, speed: F, times: F) -> F:
    """World positions (A, T, 2) of agents at poses (A, 3) driving on at `speed` (A,) for `times` (T,)."""
    local = np.zeros((len(pose), len(times), 2))
    local[..., 0] = speed[:, None] * times
    return to_global(local, pose[:, None, :])


class ConstantVelocityPredictor:
    name = "cv"

    def __init__(self, future_steps: int, dt: float) -> None:
        self.times = _times(future_steps, dt)

    def reset(self, env: DrivingEnv) -> None:
        pass

    def predict(self, obs: dict[str, NDArray[Any]], scene: Scene) -> Prediction:
        rows = tracked_rows(obs)
        pose, speed = scene.agents.pose[rows], scene.agents.speed[rows]
        traj = constant_velocity(pose, speed, self.times)[:, None]
        return Prediction.of_tracked(scene, rows, traj, np.ones((len(rows), 1)))


class RoutePredictor:
    """Privileged: each vehicle's true route at its current speed, read from the simulator."""

    name = "route"
    privileged = True

    def __init__(self, future_steps: int, dt: float) -> None:
        self.times = np.r_[0.0, _times(future_steps, dt)]
        self.env: DrivingEnv | None = None

    def reset(self, env: DrivingEnv) -> None:
        self.env = env

    def predict(self, obs: dict[str, NDArray[Any]], scene: Scene) -> Prediction:
        assert self.env is not None, "reset() first"
        rows = tracked_rows(obs)
        ids = scene.agents.ids[rows]
        by_id = {v.agent_id: v for v in self.env.sim.others}
        fut = privileged_futures([by_id[int(i)] for i in ids], self.times)[:, None, 1:]
        return Prediction.of_tracked(scene, rows, fut, np.ones((len(rows), 1)))


class LogPredictor:
    """Privileged: the scenario's logged futures (cached; recorded on a simulator of its own).

    Two modes per agent. An agent that is where its log has it gets its logged future with
    probability 1 (the second mode a copy at probability 0): in `replay` traffic that is exact.
    An agent that has reacted to the ego, and so is no longer where its log has it, has no true
    future in the log: it gets two guesses at 0.5 each, its logged path from the logged point
    nearest to it (see `ScenarioLog.futures`) and its current state continued at constant
    velocity, which shows a lane change under way. Where the log has no future for an agent (not
    logged, or it left the road), the logged mode continues at constant velocity from the agent's
    last logged state."""

    name = "log"
    privileged = True

    def __init__(self, cache: LogCache, future_steps: int, dt: float) -> None:
        self.cache = cache
        self.steps = future_steps
        self.dt = dt
        self.times = _times(future_steps, dt)
        self.log: ScenarioLog | None = None

    def reset(self, env: DrivingEnv) -> None:
        assert env.scenario is not None, "reset the env first"
        self.log = self.cache.get(env.scenario)

    def predict(self, obs: dict[str, NDArray[Any]], scene: Scene) -> Prediction:
        assert self.log is not None, "reset() first"
        rows = tracked_rows(obs)
        ids, pose, speed = scene.agents.ids[rows], scene.agents.pose[rows], scene.agents.speed[rows]
        fut, ok, start = self.log.futures(ids, scene.step, self.steps, pose[:, :2])
        for a in np.flatnonzero(~ok.all(axis=1)):
            fut[a] = self._extrapolate(fut[a], ok[a], pose[a], speed[a], int(start[a]), int(ids[a]))
        left = ~self.log.on_log(ids, scene.step, pose[:, :2])
        guess = np.where(left[:, None, None], constant_velocity(pose, speed, self.times), fut)
        probs = np.where(left[:, None], 0.5, np.array([1.0, 0.0]))
        return Prediction.of_tracked(scene, rows, np.stack([fut, guess], axis=1), probs)

    def _extrapolate(self, fut: F, ok: NDArray[np.bool_], pose: F, speed: float, start: int, agent: int) -> F:
        """Constant velocity past the last logged step (from the observed state if none is logged)."""
        assert self.log is not None
        n = int(np.argmin(ok)) if not ok.all() else len(ok)  # logged steps are a prefix
        if n:
            k = self.log.columns[agent]
            pose, speed = self.log.pose[start + n, k], float(self.log.speed[start + n, k])
        out = fut.copy()
        times = self.dt * np.arange(1, len(fut) - n + 1, dtype=np.float64)
        out[n:] = constant_velocity(pose[None], np.array([speed]), times)[0]
        return out


def encode_observation(
    net: Networks, obs: dict[str, NDArray[Any]]
) -> tuple[NDArray[np.intp], SceneContext, torch.Tensor]:
    """f_theta on one observation: the tracked agents' token rows, the scene context (its tokens
    z, (1, T, D)) and every agent token's anchors (T_a, R, K, 2)."""
    batch = obs_to_batch([obs])
    return tracked_rows(obs), net.context(batch), net.anchors(batch)[0]


def decode_prediction(
    net: Networks,
    z: torch.Tensor,
    latent: torch.Tensor,
    anchor: torch.Tensor,
    rows: NDArray[np.intp],
    scene: Scene,
    ctx: SceneContext,
    ego_head: bool = True,
    frame: torch.Tensor | None = None,
) -> Prediction:
    """Decode tracked agents' latents (z or beliefs) and the ego token into a world-frame Prediction.

    z (T, D) token encodings of one observation; latent (N, D) for the tracked rows; anchor (T_a, R, K, 2);
    ctx the observation's tokens and relative poses (batch of one), for the attention decoders.
    `ego_head`: decode the IL head's ego trajectory too (only the `il` prior reads it).
    `frame`: the beliefs' frames phi (N,), whose modes are decoded in them (`held_prediction`).
    """
    tokens = torch.as_tensor(rows, dtype=torch.long)[None]
    agents = net.decode(latent[None], anchor[rows][None], ctx, tokens)
    if frame is not None:
        agents = held_prediction(agents, frame[None])
    if ctx.inputs is not None:
        # the refinement is part of the decoder, so it reads what f_phi read (z or the beliefs);
        # the belief learns through it in hindsight (`learner.hindsight.refined_in_hindsight`)
        agents = net.with_map(agents, latent[None], ctx.inputs, tokens[0])
    agents = GMMOutput(agents.mean[0], agents.sigma[0], agents.logits[0])
    q = net.q.q1(z[0])
    pose = scene.agents.pose[rows]
    pred = Prediction.of_tracked(
        scene,
        rows,
        to_global(agents.mean.double().numpy(), pose[:, None, None, :]),
        agents.probs.double().numpy(),
        q_values=q.double().numpy(),
    )
    if ego_head:
        ego = net.decode_ego(z[0], anchor[0])
        pred.ego_traj = to_global(ego.mean.double().numpy(), scene.agents.pose[0])
        pred.ego_probs = ego.probs.double().numpy()
    return pred


class ModelPredictor:
    """The learned offline model: decode each tracked agent's token z with f_phi (frozen)."""

    name = "model"

    def __init__(self, networks: Networks) -> None:
        self.net = networks.eval().requires_grad_(False)

    def reset(self, env: DrivingEnv) -> None:
        pass

    @torch.inference_mode()
    def predict(self, obs: dict[str, NDArray[Any]], scene: Scene) -> Prediction:
        rows, ctx, anchor = encode_observation(self.net, obs)
        z = ctx.z
        return decode_prediction(self.net, z[0], z[0, rows], anchor, rows, scene, ctx)
