"""Q network on the ego token: z^e -> one value per macro-action; twin copies with targets."""

from __future__ import annotations

import copy

import torch
from torch import Tensor, nn

from learner.models.encoder import mlp


class QNetwork(nn.Module):
    def __init__(self, hidden_dim: int, num_actions: int) -> None:
        super().__init__()
        self.net = mlp([hidden_dim, 256, 256, num_actions])

    def forward(self, z_ego: Tensor) -> Tensor:
        return self.net(z_ego)


class TwinQ(nn.Module):
    """q1, q2 and their target copies (targets are never trained directly)."""

    def __init__(self, hidden_dim: int, num_actions: int) -> None:
        super().__init__()
        self.q1 = QNetwork(hidden_dim, num_actions)
        self.q2 = QNetwork(hidden_dim, num_actions)
        self.q1_target = copy.deepcopy(self.q1).requires_grad_(False)
        self.q2_target = copy.deepcopy(self.q2).requires_grad_(False)

    @torch.no_grad()
    def soft_update(self, tau: float) -> None:
        # all tensors in one call (as torch.optim.swa_utils' EMA does), not one lerp each
        targets: list[Tensor] = [*self.q1_target.parameters(), *self.q2_target.parameters()]
        online: list[Tensor] = [*self.q1.parameters(), *self.q2.parameters()]
        torch._foreach_lerp_(targets, online, tau)
