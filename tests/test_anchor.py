"""The anchors decoded modes are residuals on: constant velocity through the interpolation is exactly
the straight line it was before anchors had points, and the lane anchor follows a curved lane that
the straight line leaves, ignores lanes that point elsewhere, and goes straight where it sees none."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch

from actors.online_actor import OnlineActor
from actors.predictors import LaneMemory, Prediction
from actors.scenarios import Scenario
from common.config import AnchorName, Config
from common.layout import AGENT_FEATURES, MAP_FEATURES
from common.variants import get_variant
from learner.hindsight import hindsight_predictions
from learner.models.anchor import ANCHORS, anchor_times, constant_velocity_anchor, interpolation, lane_anchor
from learner.models.decoder import TrajectoryBasis
from learner.models.networks import Networks

RADIUS, WAYPOINTS, POLYLINES, SPEED = 30.0, 20, 6, 10.0
NA = 3  # the ego, an agent on the lane, an agent on the same spot facing the other way
Path = Callable[[float], tuple[float, float, float]]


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


def arc_pose(s: float) -> tuple[float, float, float]:
    """World pose at arc length s along a left-turning circle of `RADIUS` from the origin, heading +x."""
    a = s / RADIUS
    return RADIUS * math.sin(a), RADIUS * (1 - math.cos(a)), a


def line_pose(s: float) -> tuple[float, float, float]:
    """World pose at arc length s along the straight line from the origin, heading +x."""
    return s, 0.0, 0.0


def curved_lane(lane_valid: bool = True, paths: tuple[Path, ...] = (arc_pose,)) -> dict[str, torch.Tensor]:
    """One curved lane of POLYLINES x WAYPOINTS waypoints 1 m apart (or lanes along each of
    `paths` from the origin, POLYLINES polylines each); agents 1 and 2 at its
    start, agent 1 heading along it, agent 2 against it (the ego token is agent 0, at the same spot)."""
    count = POLYLINES * len(paths)
    polylines = torch.zeros(1, count, WAYPOINTS, len(MAP_FEATURES))
    rel_pose = torch.zeros(1, NA + count, NA + count, 3)
    for j in range(count):
        path, first = paths[j // POLYLINES], (j % POLYLINES) * WAYPOINTS
        ox, oy, oh = path(first)
        for w in range(WAYPOINTS):
            x, y, h = path(first + w)
            c, s = math.cos(oh), math.sin(oh)
            polylines[0, j, w, :4] = torch.tensor(
                [c * (x - ox) + s * (y - oy), -s * (x - ox) + c * (y - oy)] + [0.0, 0.0]
            )
            polylines[0, j, w, 2:4] = torch.tensor([math.cos(h - oh), math.sin(h - oh)])
        for a, heading in enumerate((0.0, 0.0, math.pi)):
            c, s = math.cos(heading), math.sin(heading)
            rel_pose[0, a, NA + j] = torch.tensor([c * ox + s * oy, -s * ox + c * oy, oh - heading])
    headings = (0.0, 0.0, math.pi)
    for i in range(NA):  # every agent at the origin, so only the headings differ
        for j in range(NA):
            rel_pose[0, i, j, 2] = headings[j] - headings[i]
    agents = torch.zeros(1, NA, 2, len(AGENT_FEATURES))
    agents[..., AGENT_FEATURES.index("vx")] = SPEED
    mask = torch.full((1, count, WAYPOINTS), lane_valid)
    present = torch.ones(1, NA, 2, dtype=torch.bool)
    return {
        "agents": agents,
        "agents_mask": present,
        "rel_pose": rel_pose,
        "polylines": polylines,
        "polylines_mask": mask,
    }


def off_centre(points: torch.Tensor) -> torch.Tensor:
    """Distance of points in agent 1's (the world's) frame from the circle's centreline."""
    return ((points - torch.tensor([0.0, RADIUS])).norm(dim=-1) - RADIUS).abs()


def test_the_lane_anchor_follows_a_curve_the_straight_line_leaves() -> None:
    batch = curved_lane()
    speed = torch.full((1, NA), SPEED)
    times = anchor_times(80, 0.1)
    lane = lane_anchor(batch, speed, times)[0, 1]
    assert float(off_centre(lane).max()) < 0.5
    progress = RADIUS * torch.atan2(lane[:, 0], RADIUS - lane[:, 1])  # arc length reached
    torch.testing.assert_close(progress, SPEED * times, atol=0.03 * SPEED * float(times[-1]), rtol=0)
    straight = constant_velocity_anchor(speed, times)[0, 1]
    assert float(off_centre(straight)[-1]) > 20.0


def test_a_lane_pointing_the_other_way_or_no_lane_at_all_leaves_the_agent_straight() -> None:
    speed = torch.full((1, NA), SPEED)
    times = anchor_times(80, 0.1)
    straight = constant_velocity_anchor(speed, times)
    torch.testing.assert_close(lane_anchor(curved_lane(), speed, times)[0, 2], straight[0, 2])
    torch.testing.assert_close(lane_anchor(curved_lane(lane_valid=False), speed, times), straight)


def test_at_a_fork_the_lane_anchor_holds_to_the_branch_it_took_the_step_before() -> None:
    # a straight lane and the curve leave the same spot in the same direction: which one the
    # rollout takes is a tie, which the previous step's anchor (the prior) decides
    batch = curved_lane(paths=(line_pose, arc_pose))
    speed = torch.full((1, NA), SPEED)
    times = anchor_times(80, 0.1)
    straight = constant_velocity_anchor(speed, times)
    for branch, off in ((line_pose, lambda p: p[:, 1].abs()), (arc_pose, off_centre)):
        prior = torch.full((1, NA, len(times), 2), float("nan"))
        prior[0, 1] = torch.tensor([branch(float(SPEED * t))[:2] for t in times])
        held = lane_anchor(batch, speed, times, prior)
        assert float(off(held[0, 1]).max()) < 0.5, branch.__name__
        torch.testing.assert_close(held[0, 2], straight[0, 2])  # no prior, an oncoming lane: straight on
    far = torch.full((1, NA, len(times), 2), 500.0)  # a prior nowhere near takes no lane out of reach
    assert float(off_centre(lane_anchor(curved_lane(), speed, times, far)[0, 1]).max()) < 0.5


def test_the_lane_memory_moves_an_anchor_on_to_the_next_step(smoke_cfg: Config) -> None:
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, anchor="mixed"))
    net = Networks(cfg)
    memory = LaneMemory(net)
    times, dt, heading = net.anchor_times, 0.1, 0.7
    ids = np.array([0, 7])
    poses = np.array([[0.0, 0.0, 0.0], [10.0, 5.0, heading]])
    anchor = torch.stack([constant_velocity_anchor(torch.tensor([0.0, SPEED]), times)] * 2, 1)  # (2, R, K, 2)
    assert memory.prior(ids, poses, 0.0, 4) is None  # nothing seen yet
    memory.remember(ids, poses, 0.0, anchor)
    moved = poses + np.array([[0.0, 0.0, 0.0], [SPEED * dt * math.cos(heading), SPEED * dt * math.sin(heading), 0]])
    prior = memory.prior(np.array([0, 7, 9]), moved, dt, 4)
    assert prior is not None and prior.shape == (1, 4, len(times), 2)
    # the straight line at the same speed, one step on, is the fresh anchor again
    torch.testing.assert_close(prior[0, 1], anchor[1, 0], atol=1e-4, rtol=0)
    assert bool(prior[0, 2:].isnan().all())  # an agent never seen, and a padding token
    memory.reset()
    assert memory.prior(ids, moved, dt, 4) is None


def test_with_two_anchors_the_first_half_of_the_modes_rides_the_first() -> None:
    steps, dt = 40, 0.1
    basis = TrajectoryBasis(steps, dt)
    times = anchor_times(steps, dt)
    first = torch.stack([torch.zeros_like(times), times], -1)  # sideways, to tell it apart
    second = constant_velocity_anchor(torch.tensor(3.0), times)
    out = basis(torch.zeros(4, basis.outputs), torch.stack([first, second]), torch.zeros(4))
    path = torch.einsum("tk,rkc->rtc", interpolation(steps, dt), torch.stack([first, second]))
    torch.testing.assert_close(out.mean, path[[0, 0, 1, 1]])


@pytest.mark.parametrize("kind", ["mixed"])  # both anchors, the lane's first
def test_the_learner_decodes_on_the_anchors_the_actor_predicted_with(smoke_cfg: Config, kind: AnchorName) -> None:
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, anchor=kind))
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
    assert ep.anchor.shape[2:] == (len(ANCHORS[kind]), points, 2)
    learner = hindsight_predictions(actor.agent.net, [ep], use_ego=False).pred.mean.numpy()
    np.testing.assert_allclose(learner, np.concatenate(acted[: len(ep)]), rtol=1e-4, atol=1e-3)
    lane = torch.from_numpy(ep.anchor[..., 0, :, :])  # (T, N, K, 2)
    start, end = lane[..., 0, :], lane[..., -1, :] - lane[..., -2, :]
    turn = torch.atan2(start[..., 0] * end[..., 1] - start[..., 1] * end[..., 0], (start * end).sum(-1))
    moving = (end.norm(dim=-1) > 0.5) & (start.norm(dim=-1) > 0.5)
    assert float(turn[moving].abs().max()) > 0.5  # some agent's lane anchor follows a bend
