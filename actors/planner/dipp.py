"""A DIPP-style planner (Huang et al., "Differentiable Integrated Motion Prediction and Planning"):
the predictor's most likely future of each tracked agent, then a trajectory optimiser for the ego.

The decision variable is the ego's control sequence over `planner.dipp_horizon` steps,
(acceleration, lateral speed) per step, squashed into the macro-actions' ranges so the MCTS planner
and this one can do the same things. The ego moves in the Frenet frame of its route exactly as the
environment moves it (speed never negative; s, l integrated per step), and the cost is the MCTS
node cost made smooth: the same weighted squared acceleration, jerk, lateral acceleration, route
deviation and speed-limit error, plus a soft collision term that grows as the ego enters a
safety ellipse around each agent's predicted position (an overlap indicator has no gradient).
L-BFGS minimises it. A smooth collision cost has a local minimum that drives *through* an obstacle
quickly, so the solver starts from several control sequences (the previous step's solution shifted
by one step, holding speed, braking, and nudging left or right), optimises the two cheapest and
keeps the better result; the first control is executed (receding horizon, like the MCTS agent).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from actors.env import DrivingEnv, Scene
from actors.planner.costs import EGO_SIZE
from actors.planner.macro_actions import OPTIONS
from actors.predictors import Prediction
from common.config import PlannerConfig
from learner.geometry import to_local

MARGIN_M = (1.0, 0.5)
"""Longitudinal and lateral clearance added to the half-sizes of the safety ellipse."""
SOFT_BAND = 0.2
"""Normalised ellipse depth over which the collision cost rises to about one colliding step."""
A_LO, A_HI = float(OPTIONS[:, 0].min()), float(OPTIONS[:, 0].max())
VL_MAX = float(np.abs(OPTIONS[:, 1]).max())


class TorchPath:
    """The route's piecewise-linear (s, l) -> (x, y), heading, curvature and speed limit in torch;
    differentiable in s and l within a segment (the segment index itself is a lookup)."""

    def __init__(self, path: Any) -> None:
        f64 = torch.float64
        self.points = torch.as_tensor(path.points[:-1], dtype=f64)
        self.dirs = torch.as_tensor(path.seg_dir, dtype=f64)
        self.s0 = torch.as_tensor(path.s_points[:-1], dtype=f64)
        self.interior = torch.as_tensor(path.s_points[1:-1], dtype=f64)
        self.heading = torch.as_tensor(path.seg_heading, dtype=f64)
        self.kappa = torch.as_tensor(path.seg_curvature, dtype=f64)
        limits = np.minimum(path.speed_limits[:-1], 40.0)  # an unlimited route still has a finite target
        self.limit = torch.as_tensor(limits, dtype=f64)

    def frame(self, s: Tensor, l: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        i = torch.searchsorted(self.interior, s.detach(), right=True)
        p, d, off = self.points[i], self.dirs[i], s - self.s0[i]
        x = p[..., 0] + d[..., 0] * off - d[..., 1] * l
        y = p[..., 1] + d[..., 1] * off + d[..., 0] * l
        return x, y, self.heading[i], self.kappa[i], self.limit[i]


def controls(u: Tensor) -> tuple[Tensor, Tensor]:
    """Unconstrained (T, 2) -> acceleration in [A_LO, A_HI], lateral speed in [-VL_MAX, VL_MAX]."""
    mid, half = (A_HI + A_LO) / 2, (A_HI - A_LO) / 2
    return mid + half * torch.tanh(u[:, 0]), VL_MAX * torch.tanh(u[:, 1])


def unsquash(acc: NDArray[np.float64], v_l: NDArray[np.float64]) -> NDArray[np.float64]:
    mid, half = (A_HI + A_LO) / 2, (A_HI - A_LO) / 2
    a = np.clip((acc - mid) / half, -0.999, 0.999)
    b = np.clip(v_l / VL_MAX, -0.999, 0.999)
    return np.stack([np.arctanh(a), np.arctanh(b)], axis=-1)


class DIPPProblem:
    """The cost of an ego control sequence against fixed predicted agent trajectories."""

    def __init__(self, cfg: PlannerConfig, dt: float, scene: Scene, agents_xy: Tensor, agents_size: Tensor) -> None:
        self.cfg, self.dt = cfg, dt
        self.path = TorchPath(scene.path)
        self.s, self.l, self.v, self.acc0 = scene.s, scene.l, scene.speed, scene.acceleration
        self.agents_xy = agents_xy  # (A, T, 2) most likely future, world frame
        half_len = (EGO_SIZE[0] + agents_size[:, 0]) / 2 + MARGIN_M[0]
        half_wid = (EGO_SIZE[1] + agents_size[:, 1]) / 2 + MARGIN_M[1]
        self.ellipse = torch.stack([half_len, half_wid], dim=-1)  # (A, 2)

    def rollout(self, u: Tensor) -> dict[str, Tensor]:
        acc, v_l = controls(u)
        v = torch.clamp(self.v + torch.cumsum(acc, 0) * self.dt, min=0.0)
        s = self.s + torch.cumsum(v, 0) * self.dt
        l = self.l + torch.cumsum(v_l, 0) * self.dt
        x, y, heading, kappa, limit = self.path.frame(s, l)
        # the acceleration that acts: none while stopped and braking (the env never reverses)
        acting = acc * ((v > 0) | (acc > 0))
        return {"acc": acting, "v": v, "l": l, "x": x, "y": y, "heading": heading, "kappa": kappa, "limit": limit}

    def cost(self, u: Tensor) -> Tensor:
        r = self.rollout(u)
        c = self.cfg
        jerk = torch.diff(r["acc"], prepend=r["acc"].new_tensor([self.acc0])) / self.dt
        comfort = (
            c.w_acceleration * (r["acc"] ** 2).mean()
            + c.w_jerk * (jerk**2).mean()
            + c.w_lateral_acceleration * ((r["v"] ** 2 * r["kappa"]) ** 2).mean()
        )
        tracking = c.w_route * (r["l"] ** 2).mean() + c.w_speed * ((r["v"] - r["limit"]) ** 2).mean()
        return comfort + tracking + c.w_collision * self.collision(r).mean()

    def collision(self, r: dict[str, Tensor]) -> Tensor:
        """(T,) per step: sum over agents of (1 - normalised ellipse distance)^2 inside the ellipse."""
        if self.agents_xy.shape[0] == 0:
            return r["x"].new_zeros(r["x"].shape)
        t = r["x"].shape[0]
        other = self.agents_xy[:, :t]  # (A, T, 2)
        ego = torch.stack([r["x"], r["y"], r["heading"]], -1)
        local = to_local(other, ego)  # each agent in the ego's frame
        lon, lat = local[..., 0], local[..., 1]
        d2 = (lon / self.ellipse[:, :1]) ** 2 + (lat / self.ellipse[:, 1:]) ** 2
        # scaled so that a step at the vehicles' touching distance costs about 1, like one colliding
        # step of the MCTS planner's overlap indicator, and more further in
        return ((torch.relu(1.0 - torch.sqrt(d2 + 1e-9)) / SOFT_BAND) ** 2).sum(0)


def solve(problem: DIPPProblem, u0: Tensor, iterations: int) -> tuple[Tensor, float, float]:
    """L-BFGS from u0; returns the solution and the cost before and after."""
    u = u0.clone().requires_grad_(True)
    opt = torch.optim.LBFGS([u], lr=1.0, max_iter=iterations, line_search_fn="strong_wolfe")

    def closure() -> Tensor:
        opt.zero_grad()
        loss = problem.cost(u)
        loss.backward()  # type: ignore[no-untyped-call]
        return loss

    with torch.no_grad():
        before = float(problem.cost(u))
    opt.step(closure)  # type: ignore[no-untyped-call]
    with torch.no_grad():
        after = float(problem.cost(u))
    return u.detach(), before, after


STARTS = ((0.0, 0.0), (-3.5, 0.0), (0.0, 0.8), (0.0, -0.8))
"""(acceleration, lateral speed) held over the horizon: hold speed, brake, nudge left, nudge right."""


def multi_start(
    problem: DIPPProblem, starts: list[Tensor], iterations: int, keep: int = 2
) -> tuple[Tensor, float, float]:
    """Optimise the `keep` cheapest starts; the best solution, the best start's cost and its own."""
    with torch.no_grad():
        costs = [float(problem.cost(u)) for u in starts]
    order = np.argsort(costs)[:keep]
    solved = [solve(problem, starts[i], iterations) for i in order]
    u, _, after = min(solved, key=lambda r: r[2])
    return u, costs[order[0]], after


class DIPPPolicy:
    """Most likely predictions + trajectory optimisation; `--policy dipp --predictor checkpoint`."""

    name = "dipp"

    def __init__(self, cfg: PlannerConfig, dt: float) -> None:
        self.cfg, self.dt = cfg, dt
        self._u: Tensor | None = None

    def reset(self, env: DrivingEnv) -> None:
        self._u = None

    def horizon(self, pred: Prediction) -> int:
        """Steps planned: the configured horizon, or fewer if the predictions are shorter."""
        return min(self.cfg.dipp_horizon, pred.traj.shape[2])

    def problem(self, scene: Scene, pred: Prediction) -> DIPPProblem:
        t = self.horizon(pred)
        best = pred.probs.argmax(axis=1)
        xy = pred.traj[np.arange(len(best)), best, :t] if len(best) else np.zeros((0, t, 2))
        return DIPPProblem(
            self.cfg, self.dt, scene, torch.as_tensor(xy, dtype=torch.float64), torch.as_tensor(pred.sizes)
        )

    def select_action(self, obs: dict[str, NDArray[Any]], info: dict[str, Any]) -> NDArray[np.float32]:
        pred: Prediction | None = info.get("prediction")
        if pred is None:
            raise ValueError("the DIPP policy needs a predictor (--predictor log|route|cv|checkpoint)")
        t = self.horizon(pred)
        starts = [torch.as_tensor(unsquash(np.full(t, a), np.full(t, v))) for a, v in STARTS]
        if self._u is not None:  # the previous plan, one step on, its last control repeated
            starts.insert(0, torch.cat([self._u[1:], self._u[-1:]]))
        with torch.enable_grad():
            self._u, _, _ = multi_start(self.problem(info["scene"], pred), starts, self.cfg.dipp_iterations)
        acc, v_l = controls(self._u[:1])
        return np.array([float(acc[0]), float(v_l[0])], dtype=np.float32)
