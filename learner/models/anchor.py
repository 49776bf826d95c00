"""The anchor decoded modes are residuals on: the agent keeping its current speed straight ahead.

An agent's anchor is K points, one every `ANCHOR_STRIDE` steps (`anchor_times`); the decoder
interpolates them to every step, so the prediction buffers carry R x K x 2 numbers per agent
instead of T_f x 2. R, the anchors per agent, is 1; the buffers and graphs keep its axis. The
observed lanes reach the modes through the lane refinement (`learner.models.lane_refine`), which
moves each mode by the lanes near its own points. Lane anchors under the modes were tried and
removed (docs/MEASUREMENTS.md, "Lane anchors"): their branch switches are added after the belief,
so in closed loop the belief's consistency stayed at 0.80x the offline model's (0.52x on this
anchor), for 1.28x the networks' time per decision.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from common.config import Config

ANCHOR_STRIDE = 5
"""Steps between anchor points: 0.5 s at highway-env's 10 Hz (linear between them: exact for a
straight line at constant speed)."""
ANCHORS_PER_AGENT = 1
"""R: the anchors each agent's modes are residuals on."""


def anchor_times(future_steps: int, dt: float) -> Tensor:
    """(K,) the anchor points' times: every `ANCHOR_STRIDE` steps, the last at the horizon."""
    k = math.ceil(future_steps / ANCHOR_STRIDE)
    steps = torch.clamp(ANCHOR_STRIDE * torch.arange(1, k + 1), max=future_steps)
    return dt * steps.to(torch.float32)


def anchor_shape(cfg: Config) -> tuple[int, int]:
    """(R, K): a config's anchors per agent and points per anchor, the trailing shape of the
    episode buffers' anchors before their (x, y)."""
    return ANCHORS_PER_AGENT, len(anchor_times(cfg.observation.future_steps, cfg.scenario.dt))


def interpolation(future_steps: int, dt: float) -> Tensor:
    """(T_f, K) weights taking an anchor's K points (its start, the origin, implied) to every step."""
    knots = torch.cat([torch.zeros(1), anchor_times(future_steps, dt)]).double()
    t = dt * torch.arange(1, future_steps + 1, dtype=torch.float64)
    hi = torch.searchsorted(knots, t).clamp(1, len(knots) - 1)
    frac = (t - knots[hi - 1]) / (knots[hi] - knots[hi - 1])
    w = torch.zeros(future_steps, len(knots), dtype=torch.float64)
    rows = torch.arange(future_steps)
    w[rows, hi - 1] = 1 - frac
    w[rows, hi] += frac
    return w[:, 1:].float()


def constant_velocity_anchor(speed: Tensor, times: Tensor) -> Tensor:
    """speed (...,) along each agent's heading -> (..., K, 2) points straight ahead, in its frame."""
    x = speed[..., None] * times
    return torch.stack([x, torch.zeros_like(x)], -1)


def agent_anchors(speed: Tensor, times: Tensor) -> Tensor:
    """(B, A) agent tokens at their current speeds -> (B, A, R, K, 2) their anchors, in their frames."""
    return constant_velocity_anchor(speed, times)[..., None, :, :]
