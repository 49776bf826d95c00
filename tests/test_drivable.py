"""The drivable-area geometry that the off-road metric and the decoder's two off-road terms share:
distances to observed lane centrelines through each agent's pose of the polylines, the steps it can
judge, and what each term moves (positions, or only the mode probabilities)."""

from __future__ import annotations

import math

import pytest
import torch

from learner.drivable import (
    OFFROAD_EVERY,
    OFFROAD_M,
    centreline_distance,
    lane_waypoints,
    map_prior,
    offroad_share,
    on_map,
)
from learner.losses import offroad_losses
from learner.models.gmm import GMMOutput
from learner.offline import trajectory_quality

NA, T, M = 3, 2 * OFFROAD_EVERY, 2  # ego + 2 other agents, 20 future steps, 2 modes


def scene(polyline_valid: bool = True) -> dict[str, torch.Tensor]:
    """One straight lane, 60 waypoints 1 m apart along its own x axis. Agent 1 sees it through its
    own origin along its heading; agent 2 sees it rotated, as the line x = 5 along its y axis."""
    xs = torch.arange(60, dtype=torch.float32)
    polylines = torch.stack([xs, torch.zeros_like(xs)], -1)[None, None]  # (1, 1, 60, 2)
    rel_pose = torch.zeros(1, NA + 1, NA + 1, 3)
    rel_pose[0, 2, NA] = torch.tensor([5.0, 0.0, math.pi / 2])
    return {
        "agents": torch.zeros(1, NA, 4),
        "rel_pose": rel_pose,
        "polylines": polylines,
        "polylines_mask": torch.full((1, 1, 60), polyline_valid),
    }


def along_lane(agent: int, offset: float) -> torch.Tensor:
    """(T, 2) positions 1 m apart along the lane, `offset` metres to its side, in agent's frame."""
    t = torch.arange(1, T + 1, dtype=torch.float32)
    side = torch.full_like(t, offset)
    return torch.stack([t, side], -1) if agent == 1 else torch.stack([5.0 - side, t], -1)


def test_distances_follow_each_agents_pose_of_the_lane() -> None:
    batch = scene()
    waypoints, valid = lane_waypoints(batch, 1, NA - 1)
    points = torch.stack([along_lane(1, 0.0)[:2], along_lane(2, 3.0)[:2]])[None]  # (1, 2, 2, 2)
    d = centreline_distance(points, waypoints, valid)
    torch.testing.assert_close(d, torch.tensor([[[0.0, 0.0], [3.0, 3.0]]]), atol=1e-5, rtol=0)


def test_an_agent_that_sees_no_waypoint_is_infinitely_far_and_never_judged() -> None:
    batch = scene(polyline_valid=False)
    waypoints, valid = lane_waypoints(batch, 1, NA - 1)
    target = torch.stack([along_lane(1, 0.0), along_lane(2, 0.0)])[None]
    assert torch.isinf(centreline_distance(target, waypoints, valid)).all()
    assert not on_map(target, torch.ones(1, 2, T, dtype=torch.bool), waypoints, valid).any()


def predictions(off_mode_offset: float, logits: tuple[float, float] = (0.0, 0.0)) -> GMMOutput:
    """Both other agents: mode 0 on the lane, mode 1 `off_mode_offset` metres to its side."""
    mean = torch.stack([torch.stack([along_lane(a, 0.0), along_lane(a, off_mode_offset)]) for a in (1, 2)])[
        None
    ].requires_grad_(True)  # (1, 2, M, T, 2)
    return GMMOutput(mean, torch.ones_like(mean), torch.tensor([[logits, logits]], requires_grad=True))


def futures(offset: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    target = torch.stack([along_lane(1, offset), along_lane(2, offset)])[None]
    return target, torch.ones(1, 2, T, dtype=torch.bool)


@pytest.mark.parametrize("offset, excess", [(1.5, 0.0), (3.0, 1.0), (4.5, 2.5)])
def test_the_position_measure_is_the_metres_beyond_the_lane_edge(offset: float, excess: float) -> None:
    pred = predictions(offset)
    target, valid = futures()
    loss, _ = offroad_losses(pred, target, valid, scene(), 1)
    assert float(loss.detach()) == pytest.approx(excess / M, abs=1e-5)  # averaged over the two modes


@pytest.mark.parametrize("likely, expected", [((0.0, 0.0), 0.5), ((3.0, -3.0), 0.0025), ((-3.0, 3.0), 0.9975)])
def test_the_score_measure_is_the_expected_excess_under_the_mode_probabilities(
    likely: tuple[float, float], expected: float
) -> None:
    mean = predictions(3.0).mean  # mode 0 on the lane, mode 1 1 m beyond its edge
    logits = torch.tensor([[likely, likely]])
    _, score = offroad_losses(GMMOutput(mean, torch.ones_like(mean), logits), *futures(), scene(), 1)
    assert float(score.detach()) == pytest.approx(expected, abs=1e-4)


def test_steps_whose_ground_truth_is_off_the_map_are_not_judged() -> None:
    pred = predictions(6.0)
    target, valid = futures(offset=10.0)  # the agents leave the observed map: nothing to judge
    position, score = offroad_losses(pred, target, valid, scene(), 1)
    assert float(position.detach()) == 0.0
    assert float(score.detach()) == 0.0


@pytest.mark.parametrize("likely, off", [((2.0, 0.0), 0.0), ((0.0, 2.0), 1.0)])
def test_the_metric_counts_the_most_likely_modes_points_off_the_area(likely: tuple[float, float], off: float) -> None:
    pred = predictions(OFFROAD_M + 0.5, likely)
    target, valid = futures()
    pooled = trajectory_quality(pred.mean.detach(), pred.logits.detach(), target, valid, scene())
    quality = {k: float(total / count) for k, (total, count) in pooled.items()}
    assert quality["ml_offroad"] == pytest.approx(off)
    if off == 0.0:  # the most likely mode is the ground truth itself
        assert quality["ml_second_diff"] == pytest.approx(quality["gt_second_diff"])


def side_path(agent: int, offsets: torch.Tensor) -> torch.Tensor:
    """(T, 2) positions 1 m apart along the lane at a per-step sideways offset, in agent's frame."""
    t = torch.arange(1, T + 1, dtype=torch.float32)
    return torch.stack([t, offsets], -1) if agent == 1 else torch.stack([5.0 - offsets, t], -1)


OFF = OFFROAD_M + 1.0
HALF = T // 2


@pytest.mark.parametrize(
    "modes, expected",
    [
        # the likely mode (1) off throughout, the truth's mode on the lane: a score could fix it
        ((0.0, OFF), {"ml_offroad_10": 1.0, "ml_offroad_20": 1.0, "closest_offroad": 0.0, "every_mode_offroad": 0.0}),
        # the likely mode leaves the lane halfway: only the later span counts it
        (
            (0.0, "late"),
            {"ml_offroad_10": 0.0, "ml_offroad_20": 1.0, "closest_offroad": 0.0, "every_mode_offroad": 0.0},
        ),
        # both modes off, on either side: no score can avoid it
        ((-OFF, OFF), {"ml_offroad_10": 1.0, "ml_offroad_20": 1.0, "closest_offroad": 1.0, "every_mode_offroad": 1.0}),
    ],
)
def test_the_breakdown_says_when_and_whether_a_score_could_avoid_the_off_road_points(
    modes: tuple[float, float | str], expected: dict[str, float]
) -> None:
    def offsets(mode: float | str) -> torch.Tensor:
        if mode == "late":
            return torch.cat([torch.zeros(HALF), torch.full((T - HALF,), OFF)])
        return torch.full((T,), float(mode))

    mean = torch.stack([torch.stack([side_path(a, offsets(m)) for m in modes]) for a in (1, 2)])[None]
    logits = torch.tensor([[[0.0, 2.0], [0.0, 2.0]]])  # mode 1 the more likely
    target, valid = futures()
    pooled = trajectory_quality(mean, logits, target, valid, scene(), HALF)
    assert {k: float(pooled[k][0] / pooled[k][1]) for k in expected} == pytest.approx(expected)
    # the most likely mode's whole-horizon fraction from the per-mode search equals the plain one
    plain = trajectory_quality(mean, logits, target, valid, scene())
    assert float(pooled["ml_offroad"][0]) == float(plain["ml_offroad"][0])


def test_the_map_prior_takes_its_weight_per_share_of_a_modes_points_off_the_lanes() -> None:
    late = torch.cat([torch.zeros(HALF), torch.full((T - HALF,), OFF)])  # off for its second half
    modes = (torch.zeros(T), late, torch.full((T,), OFF))
    mean = torch.stack([torch.stack([side_path(a, m) for m in modes]) for a in (1, 2)])[None]  # (1, 2, 3, T, 2)
    waypoints, valid = lane_waypoints(scene(), 1, NA - 1)
    torch.testing.assert_close(offroad_share(mean, waypoints, valid), torch.tensor([[[0.0, 0.5, 1.0]] * 2]))
    logits = torch.tensor([[[0.0, 1.0, 3.0]] * 2])
    assert map_prior(logits, mean, waypoints, valid, 0.0).equal(logits)
    torch.testing.assert_close(map_prior(logits, mean, waypoints, valid, 4.0), torch.tensor([[[0.0, -1.0, -1.0]] * 2]))
    # an agent that sees no lane has every mode at 1: its ranking is what the decoder gave
    waypoints, valid = lane_waypoints(scene(polyline_valid=False), 1, NA - 1)
    assert map_prior(logits, mean, waypoints, valid, 4.0).argmax(-1).equal(logits.argmax(-1))


def test_missing_waypoints_change_no_distance_to_the_observed_ones() -> None:
    """Placed far away instead of masked after the distances: the same nearest waypoint and distance,
    bit for bit, as masking every point's distance to it."""
    g = torch.Generator().manual_seed(0)
    points, waypoints = torch.randn(2, 3, 40, 2, generator=g) * 30, torch.randn(2, 3, 200, 2, generator=g) * 30
    valid = torch.rand(2, 3, 200, generator=g) > 0.3
    valid[1, 2] = False  # an agent that sees no waypoint
    d = torch.cdist(points.flatten(0, 1), waypoints.flatten(0, 1)).masked_fill(~valid.flatten(0, 1)[:, None], torch.inf)
    best, idx = d.min(-1)
    nearest = waypoints.flatten(0, 1).gather(1, idx[..., None].expand(-1, -1, 2))
    masked = torch.where(torch.isfinite(best), (points.flatten(0, 1) - nearest).norm(dim=-1), best)
    assert torch.equal(centreline_distance(points, waypoints, valid), masked.view(2, 3, 40))
