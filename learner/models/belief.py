"""The belief update f_rho (paper Eq. 1 and Fig. 2(c)) and the one recurrence that steps it.

    x_t = z_t + g(z_t, e_t) * MLP(e_t)                     ego-intention gate and MLP
    k_t = sigmoid(W_k [x_t, b_{t-1}]),  r_t = sigmoid(W_r [x_t, b_{t-1}])
    c_t = x_t + W_c [x_t, r_t * b_{t-1}]                   candidate
    b_t = k_t * b_{t-1} + (1 - k_t) * c_t,                 b_0 = z_0
    h_t = sigmoid(W_h [x_t, b_{t-1}])                      frame gate
    phi_t = h_t * (phi_{t-1} - dpsi_t),                    phi_0 = 0

A GRU-style update whose keep gate k can hold the previous belief (k -> 1 returns b_{t-1}) and
whose candidate can move it. The candidate is deliberately not tanh-bounded as in a GRU: z_t is a
LayerNorm output (a third of its entries beyond +-1) and the decoder was trained on it, so the
candidate is z_t plus a learned correction and b_t, a convex mix of b_{t-1} and c_t, stays on the
scale of z. Initialised with W_c = 0, a zero ego feature and the keep gate nearly shut, an
untrained f_rho gives b_t ~= z_t: the offline model's predictions. The ego feature encodes the ego's planned trajectory
in the tracked agent's frame (T_o x 3); without a plan (the variant without ego) x_t = z_t, with
the same parameters, so one checkpoint format serves every variant.

The frame the predictions are decoded in is part of the belief too (`model.frame_gate`). f_phi
decodes in the agent's current frame, so a latent held exactly still turns its whole 8 s
prediction with every change dpsi_t of the agent's heading (since its last observation): about 60%
of the offline model's frame-to-frame inconsistency, and nothing a latent can hold through a frozen
decoder. phi_t is the heading offset, from the current frame, of the frame the predictions are
made in; the gate h keeps part of the previous one (h -> 1: the predictions' heading stays fixed
in the world while the agent turns under them), and the decoded modes are rotated by phi_t about
the agent (`in_held_frame`). Shut at initialisation, like the keep gate.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from learner.geometry import rotate, wrap_angle
from learner.models.encoder import POSE_SCALE, mlp
from learner.models.gmm import GMMOutput

KEEP_BIAS_INIT = -4.0
"""Keep gate at initialisation: sigmoid(-4) = 0.018, so an untrained f_rho follows z_t."""


class BeliefUpdate(nn.Module):
    def __init__(self, hidden_dim: int, plan_steps: int, frame_gate: bool = False) -> None:
        super().__init__()
        d = hidden_dim
        self.plan_steps = plan_steps
        self.ego_mlp = mlp([plan_steps * 4, d, d])
        self.gate = nn.Sequential(mlp([2 * d, d, 1]), nn.Sigmoid())
        self.keep = nn.Linear(2 * d, d)
        self.reset = nn.Linear(2 * d, d)
        self.candidate = nn.Linear(2 * d, d)
        nn.init.zeros_(self.keep.weight)
        nn.init.constant_(self.keep.bias, KEEP_BIAS_INIT)
        nn.init.zeros_(self.candidate.weight)
        nn.init.zeros_(self.candidate.bias)
        self.frame = nn.Linear(2 * d, 1) if frame_gate else None
        if self.frame is not None:
            nn.init.zeros_(self.frame.weight)
            nn.init.constant_(self.frame.bias, KEEP_BIAS_INIT)
        last = self.ego_mlp[-1]
        assert isinstance(last, nn.Linear)
        nn.init.zeros_(last.weight)  # no ego feature until learning gives it one
        nn.init.zeros_(last.bias)

    def ego_input(self, z: Tensor, ego_plan: Tensor | None) -> Tensor:
        """x_t: z gated with the ego's plan (..., T_o, 3) in the agent's frame, or z without one."""
        if ego_plan is None:
            return z
        f = torch.cat([ego_plan[..., :2] / POSE_SCALE, torch.cos(ego_plan[..., 2:]), torch.sin(ego_plan[..., 2:])], -1)
        feat = self.ego_mlp(f.flatten(-2))
        return z + self.gate(torch.cat([z, feat], -1)) * feat

    def keep_gate(self, x: Tensor, belief: Tensor) -> Tensor:
        """k_t: how much of b_{t-1} the update keeps, per channel."""
        return torch.sigmoid(self.keep(torch.cat([x, belief], -1)))

    def frame_hold(self, x: Tensor, belief: Tensor) -> Tensor | None:
        """h_t (...,): how much of the previous frame's heading offset the predictions keep; None
        without a frame gate (predictions in the agent's current frame)."""
        if self.frame is None:
            return None
        return torch.sigmoid(self.frame(torch.cat([x, belief], -1)))[..., 0]

    def cell(self, x: Tensor, belief: Tensor) -> tuple[Tensor, Tensor | None]:
        """The recurrent step from x_t and b_{t-1}: (b_t for an agent seen before, h_t or None)."""
        return self.recur(x, belief), self.frame_hold(x, belief)

    def forward(self, z: Tensor, belief: Tensor, ego_plan: Tensor | None = None) -> Tensor:
        """z, belief: (..., D); ego_plan: (..., T_o, 3) x, y, heading in the agent's frame, or None."""
        return self.recur(self.ego_input(z, ego_plan), belief)

    def recur(self, x: Tensor, belief: Tensor) -> Tensor:
        """b_t from x_t (`ego_input`) and b_{t-1}: the part of f_rho that is sequential in time."""
        keep = self.keep_gate(x, belief)
        reset = torch.sigmoid(self.reset(torch.cat([x, belief], -1)))
        cand = x + self.candidate(torch.cat([x, reset * belief], -1))
        return keep * belief + (1.0 - keep) * cand


@dataclass
class BeliefTable:
    """Every agent's latest belief in one episode, a row per agent: its latent, its frame offset
    phi, the heading it was last seen with, and whether it has been seen yet."""

    beliefs: Tensor  # (R, D)
    frame: Tensor  # (R,) radians
    heading: Tensor  # (R,) radians, world frame
    seen: Tensor  # (R,) bool

    @classmethod
    def empty(cls, rows: int, dim: int) -> BeliefTable:
        return cls(torch.zeros(rows, dim), torch.zeros(rows), torch.zeros(rows), torch.zeros(rows, dtype=torch.bool))

    def grown(self, rows: int) -> BeliefTable:
        """The table with room for `rows` agents (new rows unseen)."""
        extra = rows - len(self.seen)
        if extra <= 0:
            return self
        return BeliefTable(
            torch.cat([self.beliefs, self.beliefs.new_zeros(extra, self.beliefs.shape[1])]),
            torch.cat([self.frame, self.frame.new_zeros(extra)]),
            torch.cat([self.heading, self.heading.new_zeros(extra)]),
            torch.cat([self.seen, self.seen.new_zeros(extra)]),
        )

    def detached(self) -> BeliefTable:
        return BeliefTable(self.beliefs.detach(), self.frame.detach(), self.heading, self.seen)


Cell = Callable[[Tensor, Tensor], tuple[Tensor, Tensor | None]]
"""`BeliefUpdate.cell`, in whichever runtime runs it (`Networks.belief_cell` at inference)."""


def step_beliefs(
    cell: Cell, table: BeliefTable, rows: Tensor, z: Tensor, x: Tensor, heading: Tensor
) -> tuple[Tensor, Tensor, BeliefTable]:
    """One step of the recurrence for the agents at table `rows` (n,) observed as z (n, D) with
    headings (n,), x = `f_rho.ego_input(z, plan)` (n, D): b_0 = z_0 and phi_0 = 0 for an agent seen
    for the first time, f_rho's `cell` for the others; agents not observed now keep their beliefs
    and frames. Returns (b, phi, table). The actor calls it once per decision and the learner once
    per step of recorded episodes, so both compute the same beliefs; x does not depend on the
    belief, so the learner computes it for all steps at once."""
    prev, seen = table.beliefs[rows], table.seen[rows]
    rec, hold = cell(x, prev)
    b = torch.where(seen[:, None], rec, z)
    if hold is None:
        phi = z.new_zeros(len(rows))
    else:
        turn = wrap_angle(heading - table.heading[rows])
        phi = torch.where(seen, hold * (table.frame[rows] - turn), torch.zeros_like(hold))
    ones = torch.ones_like(rows, dtype=torch.bool)
    return (
        b,
        phi,
        BeliefTable(
            table.beliefs.index_put((rows,), b),
            table.frame.index_put((rows,), phi),
            table.heading.index_put((rows,), heading.to(table.heading.dtype)),
            table.seen.index_put((rows,), ones),
        ),
    )


def in_held_frame(modes: Tensor, frame: Tensor) -> Tensor:
    """Modes (..., M, T_f, 2) decoded in each agent's held frame, expressed in its current frame:
    rotated by phi = frame (...) about the agent, where every decoded mode starts."""
    return rotate(modes, frame[..., None, None])


def held_prediction(out: GMMOutput, frame: Tensor) -> GMMOutput:
    """Decoded modes (..., M, T_f, ...) made in each agent's held frame (phi = frame (...)), in
    its current frame. The sigmas are not rotated: they stay on the current frame's axes (phi is
    0 while an agent drives straight, and under 0.2 rad 99% of the time on held-out expert drives)."""
    return GMMOutput(in_held_frame(out.mean, frame), out.sigma, out.logits)
