"""Belief update f_rho: b_t = z_t + W_out GRUCell(z_t + gate * ego_feature, b_{t-1}), b_0 = z_0.

The belief is a residual on the current latent observation z_t with a zero-initialised output
layer, so an untrained f_rho gives b_t = z_t: online learning starts exactly from the offline
model's predictions and the decoder keeps seeing inputs of the scale it was trained on (a bare
GRU state lives in (-1, 1), while z is a LayerNorm output with a third of its entries beyond ±1).

The ego feature encodes the ego's planned short-term trajectory expressed in the tracked agent's
frame (T_o x 3); the gate (a second MLP) lets agents the ego cannot influence ignore it. Without
an ego plan (the "online update" variant without ego) the input is z_t alone; the parameters are
the same either way, so one checkpoint format serves every variant.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from learner.models.encoder import POSE_SCALE, mlp


class BeliefUpdate(nn.Module):
    def __init__(self, hidden_dim: int, plan_steps: int) -> None:
        super().__init__()
        self.plan_steps = plan_steps
        self.ego_mlp = mlp([plan_steps * 4, hidden_dim, hidden_dim])
        self.gate = nn.Sequential(mlp([2 * hidden_dim, hidden_dim, 1]), nn.Sigmoid())
        self.cell = nn.GRUCell(hidden_dim, hidden_dim)
        self.out = nn.Linear(hidden_dim, hidden_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, z: Tensor, belief: Tensor, ego_plan: Tensor | None = None) -> Tensor:
        """z, belief: (..., D); ego_plan: (..., T_o, 3) x, y, heading in the agent's frame, or None."""
        x = z
        if ego_plan is not None:
            f = torch.cat(
                [ego_plan[..., :2] / POSE_SCALE, torch.cos(ego_plan[..., 2:]), torch.sin(ego_plan[..., 2:])],
                -1,
            )
            feat = self.ego_mlp(f.flatten(-2))
            x = z + self.gate(torch.cat([z, feat], -1)) * feat
        shape = z.shape
        h = self.cell(x.reshape(-1, shape[-1]), belief.reshape(-1, shape[-1]))
        return z + self.out(h).view(shape)
