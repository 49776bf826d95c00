"""The lane refinement of decoded modes: what it reads of the lanes near a mode's points (a smooth,
local lookup), that untrained it changes nothing, and that it trains with f_phi offline."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest
import torch

from actors.online_actor import OnlineActor
from actors.predictors import Prediction
from actors.scenarios import Scenario
from common.config import Config
from common.variants import get_variant
from learner.checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from learner.drivable import headings_of, waypoints_of
from learner.hindsight import hindsight_predictions
from learner.losses import change_frame
from learner.models.anchor import ANCHORS_PER_AGENT, anchor_times
from learner.models.gmm import GMMOutput
from learner.models.lane_refine import (
    AWAY,
    COARSE_EVERY,
    FAR_M,
    FEATURES,
    POLYLINES,
    SIGMA_M,
    LaneRefinement,
    Lanes,
    lane_features,
)
from learner.models.networks import Networks
from learner.offline import offline_losses
from tests.test_models import make_batch as model_batch

N_W = 20


def lanes(*lateral: float, heading: float = 0.0, valid: bool = True) -> Lanes:
    """Straight parallel lanes along x from -10 m, one per lateral offset, 1 m waypoints; one agent."""
    xs = torch.arange(-10, N_W - 10, dtype=torch.float32)
    points = torch.stack([torch.stack([xs, torch.full_like(xs, y)], -1) for y in lateral])  # (N_m, N_w, 2)
    n_m = len(lateral)
    return Lanes.of_points(
        points[None, None], torch.full((1, 1, n_m, N_W), valid), torch.full((1, 1, n_m, N_W), heading)
    )


def at(*points: tuple[float, float]) -> torch.Tensor:
    """(1, 1, 1, P, 2): one mode's points of the one agent."""
    return torch.tensor(points, dtype=torch.float32)[None, None, None]


def softmax_over_all(point: torch.Tensor, lane: Lanes) -> torch.Tensor:
    """The features written out for one point over every waypoint (what the lookup approximates)."""
    wp, direction = lane.local[..., :2].reshape(-1, 2), lane.local[..., 2:].reshape(-1, 2)  # one agent, own frame
    d2 = ((wp - point) ** 2).sum(-1)
    w = torch.softmax(-d2 / (2 * SIGMA_M**2), 0)
    offset = (w[:, None] * wp).sum(0) - point
    return torch.cat([offset / 5, (w[:, None] * direction).sum(0), d2.min().sqrt()[None] / 5])


def test_a_point_reads_the_weighted_waypoints_near_it() -> None:
    lane = lanes(0.0, 4.0, heading=0.3)  # no more polylines than a point weighs: every waypoint counts
    pts = at((2.3, 1.0), (5.0, 3.9), (-4.0, -7.0))
    got = lane_features(pts, lane)[0, 0, 0]
    for i, point in enumerate(pts[0, 0, 0]):
        torch.testing.assert_close(got[i], softmax_over_all(point, lane), atol=1e-5, rtol=0)
    # on a lone lane's centre: no offset across it, its direction at full length
    on = lane_features(at((3.0, 4.0)), lanes(4.0, heading=0.3))[0, 0, 0, 0]
    assert abs(float(on[1])) < 0.01 and abs(float(on[4])) < 1e-6
    torch.testing.assert_close(on[2:4], torch.tensor([math.cos(0.3), math.sin(0.3)]), atol=1e-3, rtol=0)


def test_polylines_beyond_the_nearest_few_change_nothing() -> None:
    near = [0.0, 4.0, 8.0][:POLYLINES]
    pts = at((1.0, 2.5), (6.0, 0.4))
    far = lanes(*near, *[40.0 + 4 * i for i in range(6)])
    torch.testing.assert_close(lane_features(pts, far), lane_features(pts, lanes(*near)), atol=1e-6, rtol=0)


def test_the_lookup_is_continuous_between_two_lanes() -> None:
    # a hard nearest waypoint would flip the offset by a lane width (0.8 in its units) at the midline
    lane = lanes(0.0, 4.0)
    ys = torch.arange(0.0, 4.0001, 0.01)
    feats = lane_features(torch.stack([torch.full_like(ys, 3.0), ys], -1)[None, None, None], lane)[0, 0, 0]
    step = (feats[1:, :4] - feats[:-1, :4]).abs().max()
    assert float(step) < 0.02


@pytest.mark.parametrize("valid", [False, True])
def test_an_agent_without_waypoints_reads_as_far_at_every_point(valid: bool) -> None:
    lane = lanes(0.0, valid=valid)
    feats = lane_features(at((1.0, 0.0), (30.0, 0.0)), lane)[0, 0, 0]
    if valid:
        assert float(feats[0, 4]) < 1e-6 and float(feats[1, 4]) == pytest.approx(FAR_M / 5)
    else:
        torch.testing.assert_close(feats, torch.tensor([[0, 0, 0, 0, FAR_M / 5]] * 2), atol=0, rtol=0)


def reference_features(points: torch.Tensor, lane: Lanes) -> torch.Tensor:
    """`lane_features` written out in torch for agents that all see a lane: the nearest polylines
    on the coarse waypoints, then the softmax over their waypoints."""
    b, a, m, p, _ = points.shape
    q = points.reshape(b * a, m * p, 2)
    # `of_points` lanes: each agent's own table, already in its frame; a missing waypoint far away
    table = torch.cat([torch.where(lane.valid[..., None], lane.local[..., :2], AWAY), lane.local[..., 2:]], -1)
    coarse = ((table[:, None, :, ::COARSE_EVERY, :2] - q[:, :, None, None]) ** 2).sum(-1).amin(-1)
    lines = coarse.topk(POLYLINES, dim=-1, largest=False).indices  # (R, Q, k)
    cand = table[torch.arange(len(q))[:, None, None], lines].flatten(2, 3)
    d2 = ((cand[..., :2] - q[:, :, None]) ** 2).sum(-1)
    w = torch.softmax(d2 / (-2 * SIGMA_M**2), dim=-1)
    mixed = (w[..., None] * cand).sum(-2)
    near = d2.amin(-1, keepdim=True).sqrt().clamp(max=FAR_M)
    feats = torch.cat([(mixed[..., :2] - q).clamp(-FAR_M, FAR_M) / 5, mixed[..., 2:], near / 5], -1)
    return feats.view(b, a, m, p, FEATURES)


def test_the_lookup_is_its_torch_reference_on_many_lanes() -> None:
    g = torch.Generator().manual_seed(1)
    points = torch.randn(2, 3, 50, N_W, 2, generator=g) * 30
    valid = torch.rand(2, 3, 50, N_W, generator=g) > 0.3
    lane = Lanes.of_points(points, valid, torch.randn(2, 3, 50, N_W, generator=g))
    pts = torch.randn(2, 3, 6, 8, 2, generator=g) * 30
    torch.testing.assert_close(lane_features(pts, lane), reference_features(pts, lane), atol=1e-5, rtol=0)


def test_agents_with_and_without_lanes_read_each_their_own() -> None:
    # every agent seeing a lane takes the lookup without copies; one that does not, the masked one:
    # each agent's features are what it reads alone
    g = torch.Generator().manual_seed(0)
    points = torch.randn(1, 3, 50, N_W, 2, generator=g) * 30
    valid = torch.rand(1, 3, 50, N_W, generator=g) > 0.3
    heading = torch.randn(1, 3, 50, N_W, generator=g)
    pts = torch.randn(1, 3, 2, 8, 2, generator=g) * 30
    both = lane_features(pts, Lanes.of_points(points, valid, heading))
    valid[0, 1] = False
    masked = lane_features(pts, Lanes.of_points(points, valid, heading))
    for i in range(3):
        alone = Lanes.of_points(points[:, i : i + 1], valid[:, i : i + 1], heading[:, i : i + 1])
        assert torch.equal(masked[:, i : i + 1], lane_features(pts[:, i : i + 1], alone))
    assert torch.equal(both[:, [0, 2]], masked[:, [0, 2]])
    assert torch.equal(masked[0, 1, ..., 4], torch.full((2, 8), FAR_M / 5))


def test_lanes_of_a_batch_drop_agents_not_present(smoke_cfg: Config) -> None:
    cfg = smoke_cfg
    ds_batch = make_batch(cfg)
    ds_batch["agents_mask"][0, 2, -1] = False
    lane = Lanes.of(ds_batch, torch.arange(1, 4))
    assert lane.local.shape == (2, cfg.observation.num_polylines, cfg.observation.waypoints, 4)
    assert lane.source.tolist() == [0, 0, 0, 1, 1, 1] and lane.frame.shape == (6, cfg.observation.num_polylines, 3)
    assert lane.present.tolist() == [True, False, True, True, True, True]
    feats = lane_features(torch.zeros(2, 3, 1, 2, 2), lane)
    assert torch.equal(feats[0, 1], torch.tensor([[[0, 0, 0, 0, FAR_M / 5]] * 2]))  # not present: far
    assert (feats[0, 0, ..., 4] < FAR_M / 5).all()


def test_the_lookup_moves_each_polyline_into_the_agents_frame_as_torch_does(smoke_cfg: Config) -> None:
    # an observation's polylines each in their own frame, an episode's in the world's: both as if
    # every agent's table had been built in its frame first
    batch, tokens = make_batch(smoke_cfg), torch.arange(1, 4)
    points, valid = waypoints_of(batch, tokens)
    valid = valid & batch["agents_mask"][:, tokens, -1].bool()[..., None, None]
    built = Lanes.of_points(points, valid, headings_of(batch, tokens))
    g = torch.Generator().manual_seed(2)
    pts = torch.randn(2, 3, 4, 8, 2, generator=g) * 20
    torch.testing.assert_close(
        lane_features(pts, Lanes.of(batch, tokens)), lane_features(pts, built), atol=1e-5, rtol=0
    )
    world = torch.randn(2, 6, N_W, 3, generator=g) * torch.tensor([80.0, 80.0, 3.0])
    world_valid = torch.rand(2, 6, N_W, generator=g) > 0.2
    pose = torch.randn(3, 3, generator=g) * torch.tensor([80.0, 80.0, 3.0])
    source = torch.tensor([0, 1, 1])
    rows = change_frame(world[source, ..., :2].double(), torch.zeros(3, 3).double(), pose.double()).float()
    heading = world[source, ..., 2] - pose[:, 2, None, None]
    own = Lanes.of_points(rows[:, None], world_valid[source][:, None], heading[:, None])
    q = torch.randn(3, 1, 4, 8, 2, generator=g) * 20
    # the reference rounds each agent's table to float32 first; the lookup moves world metres in float64
    torch.testing.assert_close(
        lane_features(q, Lanes.of_world(world, world_valid, source, pose)), lane_features(q, own), atol=1e-4, rtol=0
    )


def prediction(modes: int = 3, steps: int = 80) -> GMMOutput:
    g = torch.Generator().manual_seed(0)
    mean = torch.cumsum(torch.rand(1, 1, modes, steps, 2, generator=g), -2)
    return GMMOutput(mean, torch.ones_like(mean), torch.randn(1, 1, modes, generator=g))


def test_an_untrained_refinement_returns_the_decoders_modes() -> None:
    pred, refine = prediction(), LaneRefinement(16, 80, 0.1, stages=2)
    outs = refine(pred, torch.randn(1, 1, 16), lanes(0.0, 4.0))
    assert len(outs) == 2
    for out in outs:
        torch.testing.assert_close(out.mean, pred.mean, atol=0, rtol=0)
        torch.testing.assert_close(out.logits, pred.logits, atol=0, rtol=0)


def test_a_refined_mode_still_starts_at_the_agent_and_stays_smooth() -> None:
    pred, refine = prediction(), LaneRefinement(16, 80, 0.1, stages=1)
    with torch.no_grad():
        refine.output_layer(0).bias.normal_(0, 1.0)  # a large residual on every coefficient
        out = refine(pred, torch.randn(1, 1, 16), lanes(0.0, 4.0))[0]
    moved = out.mean - pred.mean
    assert float(moved.abs().max()) > 1.0
    at_zero = 2 * moved[..., 0, :] - moved[..., 1, :]  # extrapolated to t = 0, where b_0 has no term
    assert float(at_zero.abs().max()) < 0.05 * float(moved.abs().max())
    second = moved[..., 2:, :] - 2 * moved[..., 1:-1, :] + moved[..., :-2, :]
    flips = (torch.sign(second[..., 1:, :]) != torch.sign(second[..., :-1, :])).sum(-2)
    assert int(flips.max()) <= 5  # a degree-7 polynomial's curvature turns at most 5 times: no zig-zag


def make_batch(cfg: Config) -> dict[str, torch.Tensor]:
    """Random model inputs with futures, as the offline dataset's batches have them."""
    batch = model_batch(cfg)
    b, na = batch["agents"].shape[:2]
    g = torch.Generator().manual_seed(1)
    batch["futures"] = torch.cumsum(torch.rand(b, na, cfg.observation.future_steps, 2, generator=g), -2)
    batch["futures_valid"] = torch.ones(b, na, cfg.observation.future_steps, dtype=torch.bool)
    return batch


def test_an_untrained_refinement_leaves_the_offline_loss_and_gets_gradients(smoke_cfg: Config) -> None:
    torch.manual_seed(0)
    cfg = smoke_cfg
    off = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, lane_refinement=0))
    on = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, lane_refinement=1))
    net_off, net_on = Networks(off), Networks(on)
    net_on.load_state_dict({**net_on.state_dict(), **net_off.state_dict()})
    batch = make_batch(cfg)
    loss_off, _ = offline_losses(net_off, batch)
    loss_on, _ = offline_losses(net_on, batch)
    torch.testing.assert_close(loss_on["loss"], loss_off["loss"])
    loss_on["loss"].backward()
    assert net_on.refine is not None
    assert float(net_on.refine.output_layer(0).weight.grad.abs().sum()) > 0  # type: ignore[union-attr]


def test_every_refinement_stage_has_features_per_point() -> None:
    refine = LaneRefinement(16, 80, 0.1, stages=1)
    assert refine.points == 8
    first = next(refine.stages[0].children())
    assert isinstance(first, torch.nn.Linear) and first.in_features == 16 + 8 * (2 + FEATURES)


def test_a_checkpoint_saved_before_the_refinement_loads_without_it(smoke_cfg: Config, tmp_path: Path) -> None:
    off = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, lane_refinement=0))
    path = tmp_path / "c.pt"
    save_checkpoint(path, Checkpoint(off, Networks(off).state_dict()))
    raw = torch.load(path, weights_only=True)
    del raw["config"]["model"]["lane_refinement"]  # as every checkpoint from before the key
    torch.save(raw, path)
    ck = load_checkpoint(path)
    assert ck.config.model.lane_refinement == 0
    net = Networks(ck.config)
    net.load_state_dict(ck.model)
    assert net.refine is None
    on = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, lane_refinement=2))
    with pytest.raises(CheckpointError, match="refine"):  # a refined model expects the stages' weights
        load_checkpoint(path, expect=on)


def refined_actor(cfg: Config, seed: int = 0) -> OnlineActor:
    """An online actor whose model has two refinement stages that move every mode (random output
    layers) and a random f_rho, acting greedily on Q so it decodes at every step; without the map
    prior, which only the actors apply (the learner never trains through it)."""
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, lane_refinement=2, offroad_prior=0.0))
    net = Networks(cfg)
    assert net.refine is not None
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for i in range(2):
            layer = net.refine.output_layer(i)
            layer.weight.copy_(0.05 * torch.randn(layer.weight.shape, generator=gen))
            layer.bias.copy_(0.5 * torch.randn(layer.bias.shape, generator=gen))
        for p in net.belief.parameters():  # contracting, as in the belief's own equality test
            p.copy_(0.1 * torch.randn(p.shape, generator=gen))
    variant = dataclasses.replace(get_variant("mcts-dqn-online-ego"), search=False)
    return OnlineActor(cfg, variant, net, seed=seed, suite="test")


def test_the_learner_refines_the_modes_the_actor_refined(smoke_cfg: Config) -> None:
    actor = refined_actor(smoke_cfg)
    agent, acted = actor.agent, []
    predict = agent.predict

    def recording(obs: Any, scene: Any) -> Prediction:
        pred = predict(obs, scene)
        acted.append(pred)
        return pred

    agent.predict = recording  # type: ignore[method-assign]
    _, ep = actor.run_episode(Scenario("roundabout", 900000), 0.0, lambda t: None)
    o = smoke_cfg.observation
    assert ep.lane_index.shape == (len(ep), o.num_polylines) and ep.step_lanes()[0].shape[1:] == (
        o.num_polylines,
        o.waypoints,
        3,
    )
    points = len(anchor_times(smoke_cfg.observation.future_steps, smoke_cfg.scenario.dt))
    assert ep.anchor.shape[2:] == (ANCHORS_PER_AGENT, points, 2)  # the anchors the actor decoded on
    with torch.no_grad():
        h = hindsight_predictions(agent.net, [ep], use_ego=True)
    counts = (ep.ids >= 0).sum(-1).tolist()
    means = torch.split(h.pred.mean, counts)
    probs = torch.split(h.pred.probs, counts)
    for t, pred in enumerate(acted[: len(ep)]):
        torch.testing.assert_close(means[t].double(), torch.from_numpy(pred.local()), atol=2e-3, rtol=0)
        torch.testing.assert_close(probs[t].double(), torch.from_numpy(pred.probs), atol=1e-4, rtol=0)
    agent.net.refine = None  # the same episode without the refinement: the modes it moved
    with torch.no_grad():
        plain = hindsight_predictions(agent.net, [ep], use_ego=True)
    moved = float((plain.pred.mean - h.pred.mean).abs().max())
    assert moved > 0.5, "the refinement moves the modes, so the comparison tests its replay"
