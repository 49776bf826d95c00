"""The anchor decoded modes are residuals on: constant velocity through the interpolation is exactly
the straight line, and the learner decodes on the anchors the actor predicted with."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from actors.online_actor import OnlineActor
from actors.predictors import Prediction
from actors.scenarios import Scenario
from common.config import Config
from common.variants import get_variant
from learner.hindsight import hindsight_predictions
from learner.models.anchor import ANCHORS_PER_AGENT, anchor_times, constant_velocity_anchor, interpolation
from learner.models.decoder import TrajectoryBasis
from learner.models.networks import Networks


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


def test_the_learner_decodes_on_the_anchors_the_actor_predicted_with(smoke_cfg: Config) -> None:
    cfg = smoke_cfg
    actor = OnlineActor(cfg, get_variant("mcts-online"), Networks(cfg), seed=0, suite="test")
    acted: list[np.ndarray] = []
    predict = actor.agent.predict

    def recording(obs: dict[str, Any], scene: Any) -> Prediction:
        pred = predict(obs, scene)
        acted.append(pred.local())
        return pred

    actor.agent.predict = recording  # type: ignore[method-assign]
    # greedy: an exploring decision decodes nothing, so there would be no prediction to compare
    _, ep = actor.run_episode(Scenario("intersection", 900001), 0.0, lambda t: None)
    points = len(anchor_times(cfg.observation.future_steps, cfg.scenario.dt))
    assert ep.anchor.shape[2:] == (ANCHORS_PER_AGENT, points, 2)
    learner = hindsight_predictions(actor.agent.net, [ep], use_ego=False).pred.mean.numpy()
    np.testing.assert_allclose(learner, np.concatenate(acted[: len(ep)]), rtol=1e-4, atol=1e-3)
