"""The anchor decoded modes are residuals on: constant velocity through the interpolation is exactly
the straight line. (That the learner decodes on the anchors the actor predicted with is
`test_lane_refine.test_the_learner_refines_the_modes_the_actor_refined`.)"""

from __future__ import annotations

import pytest
import torch

from learner.models.anchor import anchor_times, constant_velocity_anchor, interpolation
from learner.models.decoder import TrajectoryBasis


@pytest.mark.parametrize("steps", [80, 23, 3])
def test_constant_velocity_interpolates_to_the_straight_line_at_every_step(steps: int) -> None:
    dt = 0.1
    times = anchor_times(steps, dt)
    assert float(times[-1]) == pytest.approx(steps * dt)
    speed = torch.tensor([0.0, 7.5, 12.0])
    basis = TrajectoryBasis(steps, dt)
    out = basis(torch.zeros(3, 1, basis.outputs), constant_velocity_anchor(speed[:, None], times), torch.zeros(3, 1))
    t = dt * torch.arange(1, steps + 1)
    want = torch.stack([speed[:, None] * t, torch.zeros(3, steps)], -1)
    torch.testing.assert_close(out.mean[:, 0], want, atol=1e-5, rtol=0)
    w = interpolation(steps, dt)  # with the origin's weight, each step's weights sum to 1
    assert bool((w >= -1e-6).all()) and bool((w.sum(-1) <= 1 + 1e-6).all())
