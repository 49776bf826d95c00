"""Map refinement of decoded modes: each stage looks up the lanes near every mode's own points and
moves the mode by a smooth residual, and rescores it (MTR's dynamic map collection, made small).

A decoder that reads only an agent's latent has to recall from it where the road goes 60-160 m
ahead, and at 4-8 s its most likely mode left the observed lanes at 11-18% of the judged points
(docs/MEASUREMENTS.md); score terms and priors could not put a mode on a road that no mode was on.
Here the lanes themselves are the input: for every 1 s point of a mode, the offset to the nearby
centreline waypoints and their direction, Gaussian-weighted over the nearest few so the input moves
continuously with the point (a hard nearest waypoint flips between two lanes and would make the
mode jump). The residual is in the decoder's Bernstein basis without its b_0 term, so a refined
mode still starts at the agent and stays as smooth as the decoder's; the lookup carries no
gradient (a point does not learn to move by where the waypoints are), the residual does.

Refinement runs on predictions in each agent's current frame, after the decoder (and after a held
belief frame is undone), and reads the latent the modes were decoded from: z for the offline
model, the belief for the online one, as the rest of f_phi. It is trained offline with f_phi and
frozen online like f_theta. Episode buffers carry each step's lanes, so the belief's hindsight loss
re-runs the refinement on the re-run beliefs as the actor ran it, and f_rho learns through it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from learner.drivable import headings_of, waypoints_of
from learner.lookup import point_features
from learner.losses import change_frame
from learner.models.decoder import RESIDUAL_SCALE, TrajectoryBasis
from learner.models.encoder import POSE_SCALE, mlp
from learner.models.gmm import GMMOutput

POINT_EVERY = 10
"""Steps between the points a stage looks up lanes for (1 s at 0.1 s steps)."""
POLYLINES = 3
"""Polylines whose waypoints a point weighs: the lane it is in and both neighbours."""
COARSE_EVERY = 5
"""Waypoints (1 m apart) between those the polylines are chosen on: off by at most 2.5 m."""
SIGMA_M = 2.0
"""Width of the Gaussian weights: half a lane, so the lane a point is in outweighs the next one."""
FAR_M = 20.0
"""Distances beyond this read as this far: the mode is off the map, and how far no longer matters."""
AWAY = 1e4
"""Metres: where a missing waypoint is placed; its Gaussian weight underflows to exactly 0."""
FEATURES = 5
"""Per point: offset to the weighted waypoints (x, y), their mean direction (cos, sin), distance."""


@dataclass
class Lanes:
    """The observed centreline waypoints in the frame of each of some agents, as one table a
    lookup gathers from once: position and lane direction, a missing waypoint placed `AWAY`, so
    that no distance needs a mask and its weight is exactly 0."""

    table: Tensor  # (B, A, N_m, N_w, 4): x, y, cos, sin
    seen: Tensor  # (B, A): agents with at least one waypoint

    @classmethod
    def of(cls, batch: dict[str, Tensor], tokens: Tensor) -> Lanes:
        """The lanes of agent tokens `tokens` (A,) of every sample of `batch`; none for an agent
        not present now (a padding token has no prediction anyone reads)."""
        points, valid = waypoints_of(batch, tokens)
        heading = headings_of(batch, tokens)
        valid = valid & batch["agents_mask"][:, tokens, -1].bool()[..., None, None]
        return cls.of_points(points, valid, heading)

    @classmethod
    def of_world(cls, lanes: Tensor, valid: Tensor, pose: Tensor) -> Lanes:
        """From world waypoints (R, L, N_w, 3: x, y, lane heading) and their validity (R, L, N_w),
        each row in the frame of its own agent at world pose (R, 3): R samples of one agent each
        (what an episode buffer carries, `actors.predictors.observed_lanes`)."""
        lanes, pose = lanes.double(), pose.double()  # world metres: relative first, then float32
        points = change_frame(lanes[..., :2], torch.zeros_like(pose), pose).float()
        heading = (lanes[..., 2] - pose[:, 2, None, None]).float()
        return cls.of_points(points[:, None], valid[:, None], heading[:, None])

    @classmethod
    def of_points(cls, points: Tensor, valid: Tensor, heading: Tensor) -> Lanes:
        """From waypoints (B, A, N_m, N_w, 2), their validity and lane direction (radians)."""
        xy = torch.where(valid[..., None], points, torch.full_like(points, AWAY))
        table = torch.cat([xy, torch.cos(heading)[..., None], torch.sin(heading)[..., None]], -1)
        return cls(table, valid.flatten(2).any(-1))


def lane_features(points: Tensor, lanes: Lanes) -> Tensor:
    """(B, A, M, P, 2) mode points in their agents' frames -> (B, A, M, P, `FEATURES`): the offset
    from each point to the waypoints of its `POLYLINES` nearest polylines, weighted by a Gaussian
    of their distance (a softmax, so in effect the nearest few, and continuous in the point), their
    weighted direction (a unit vector shortened where directions disagree, as at a merge), and the
    nearest distance; metres / 5. The polylines are chosen on every `COARSE_EVERY`-th waypoint,
    which cuts the distances computed about fivefold. An agent with no waypoint (or not present)
    reads as `FAR_M` away at every point. Compiled (`learner.lookup.point_features`); no graph."""
    b, a, m, p, _ = points.shape
    n_m, n_w = lanes.table.shape[2:4]
    q = points.detach().reshape(b * a, m * p, 2).float().contiguous().numpy()
    table = lanes.table.reshape(b * a, n_m, n_w, 4).float().contiguous().numpy()
    seen = lanes.seen.reshape(b * a).contiguous().numpy()
    out = point_features(q, table, seen, COARSE_EVERY, min(POLYLINES, n_m), SIGMA_M, FAR_M)
    return torch.from_numpy(out).view(b, a, m, p, FEATURES)


class LaneRefinement(nn.Module):
    """`stages` refinements of decoded modes; each reads the agent's latent, the mode's own 1 s
    points and `lane_features` there, and adds a position residual and a score change. The output
    layers start at zero, so an untrained refinement returns the decoder's modes."""

    def __init__(self, hidden_dim: int, future_steps: int, dt: float, stages: int) -> None:
        super().__init__()
        basis = self.basis = TrajectoryBasis(future_steps, dt)  # the decoder's polynomials; no weights
        self.points = basis.position.shape[0] // POINT_EVERY
        width = hidden_dim + self.points * (2 + FEATURES)
        self.stages = nn.ModuleList(
            mlp([width, 2 * hidden_dim, 2 * hidden_dim, 2 * basis.degree + 1]) for _ in range(stages)
        )
        for i in range(stages):
            nn.init.zeros_(self.output_layer(i).weight)
            nn.init.zeros_(self.output_layer(i).bias)

    def output_layer(self, stage: int) -> nn.Linear:
        """The last layer of stage `stage`: the residual coefficients and the score change."""
        mlp_layers = self.stages[stage]
        assert isinstance(mlp_layers, nn.Sequential)
        layer = mlp_layers[-1]
        assert isinstance(layer, nn.Linear)
        return layer

    def forward(self, pred: GMMOutput, latent: Tensor, lanes: Lanes) -> list[GMMOutput]:
        """Every stage's output for `pred` (B, A, M, T_f, ...) of agents with latents (B, A, D)."""
        outs = []
        for stage in self.stages:
            pts = pred.mean[..., POINT_EVERY - 1 :: POINT_EVERY, :].detach()
            with torch.no_grad():
                feats = lane_features(pts, lanes)
            x = torch.cat(
                [
                    latent[..., None, :].expand(*pred.logits.shape, -1),
                    (pts / POSE_SCALE).flatten(-2),
                    feats.flatten(-2),
                ],
                -1,
            )
            out = stage(x)
            coef = out[..., :-1].unflatten(-1, (-1, 2))
            mean = pred.mean + RESIDUAL_SCALE * torch.einsum("tk,...kc->...tc", self.basis.position, coef)
            pred = GMMOutput(mean, pred.sigma, pred.logits + out[..., -1])
            outs.append(pred)
        return outs
