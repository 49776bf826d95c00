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
frozen online like f_theta. Episode buffers carry the lanes each step's observation held, so the belief's hindsight loss
re-runs the refinement on the re-run beliefs as the actor ran it, and f_rho learns through it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from learner.drivable import MAP_COS_H, MAP_SIN_H, as_numpy, polyline_poses
from learner.lookup import point_features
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
    """The observed centreline waypoints of some agents, as the compiled lookup reads them: tables
    of waypoints each in a source frame, and per agent which table it sees and where each of its
    polylines' source frames lies in the agent's frame. The lookup moves the waypoints into each
    agent's frame itself, so no table per agent is built here (an observation's polylines are each
    in their own frame, an episode buffer's in the world's, shared by every agent of a step)."""

    local: Tensor  # (S, N_m, N_w, 4): x, y, direction cos, sin, in each polyline's source frame
    valid: Tensor  # (S, N_m, N_w)
    source: Tensor  # (R,) int64: the table each agent sees
    frame: Tensor  # (R, N_m, 3): each polyline's source frame (x, y, heading) in the agent's frame
    present: Tensor  # (R,) bool: agents not present read as far from every lane

    @classmethod
    def of(cls, batch: dict[str, Tensor], tokens: Tensor) -> Lanes:
        """The lanes of agent tokens `tokens` (A,) of every sample of `batch`, agents in (sample,
        token) order; none for an agent not present now (a padding token has no prediction anyone
        reads)."""
        polylines, (b, a) = batch["polylines"], (batch["agents"].shape[0], len(tokens))
        local = torch.cat([polylines[..., :2], polylines[..., MAP_COS_H, None], polylines[..., MAP_SIN_H, None]], -1)
        return cls(
            local,
            batch["polylines_mask"].bool(),
            torch.arange(b).repeat_interleave(a),
            polyline_poses(batch, tokens).reshape(b * a, -1, 3),
            batch["agents_mask"][:, tokens, -1].bool().reshape(b * a),
        )

    @classmethod
    def of_world(cls, lanes: Tensor, valid: Tensor, source: Tensor, pose: Tensor) -> Lanes:
        """From world waypoints (S, L, N_w, 3: x, y, lane heading) and their validity (S, L, N_w),
        agent r seeing table `source[r]` from its world pose `pose[r]` (an episode buffer's tables,
        `EpisodeBuffer.step_lanes`)."""
        local = torch.stack([lanes[..., 0], lanes[..., 1], torch.cos(lanes[..., 2]), torch.sin(lanes[..., 2])], -1)
        pose = pose.double()  # the world origin seen from each agent: world metres, so in float64
        c, s = torch.cos(pose[:, 2]), torch.sin(pose[:, 2])
        x, y = pose[:, 0], pose[:, 1]
        origin = torch.stack([-(c * x + s * y), s * x - c * y, -pose[:, 2]], -1)
        frame = origin[:, None].expand(-1, lanes.shape[1], -1)
        return cls(local, valid.bool(), source, frame, torch.ones(len(source), dtype=torch.bool))

    @classmethod
    def of_points(cls, points: Tensor, valid: Tensor, heading: Tensor) -> Lanes:
        """From waypoints (B, A, N_m, N_w, 2) already in each agent's frame, their validity and
        lane direction (radians)."""
        b, a, n_m = points.shape[:3]
        local = torch.cat([points, torch.cos(heading)[..., None], torch.sin(heading)[..., None]], -1)
        return cls(
            local.flatten(0, 1),
            valid.flatten(0, 1),
            torch.arange(b * a),
            points.new_zeros(b * a, n_m, 3),
            torch.ones(b * a, dtype=torch.bool),
        )


def lane_features(points: Tensor, lanes: Lanes) -> Tensor:
    """(B, A, M, P, 2) mode points in their agents' frames -> (B, A, M, P, `FEATURES`): the offset
    from each point to the waypoints of its `POLYLINES` nearest polylines, weighted by a Gaussian
    of their distance (a softmax, so in effect the nearest few, and continuous in the point), their
    weighted direction (a unit vector shortened where directions disagree, as at a merge), and the
    nearest distance; metres / 5. The polylines are chosen on every `COARSE_EVERY`-th waypoint,
    which cuts the distances computed about fivefold. An agent with no waypoint (or not present)
    reads as `FAR_M` away at every point. Compiled (`learner.lookup.point_features`); no graph."""
    b, a, m, p, _ = points.shape
    q = points.detach().reshape(b * a, m * p, 2)
    n_m = lanes.local.shape[1]
    out = point_features(
        as_numpy(q),
        as_numpy(lanes.local),
        as_numpy(lanes.valid),
        lanes.source.contiguous().numpy(),
        lanes.frame.detach().double().contiguous().numpy(),  # world metres from hindsight
        as_numpy(lanes.present),
        COARSE_EVERY,
        min(POLYLINES, n_m),
        SIGMA_M,
        FAR_M,
        AWAY,
    )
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
