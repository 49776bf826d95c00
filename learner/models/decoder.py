"""GMM trajectory decoder f_phi: a latent (z or belief b) -> M modes x T_f x (x, y, sigma_x, sigma_y) + logits."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from learner.models.encoder import mlp

MIN_SIGMA = 0.05  # metres; keeps the Gaussian log-likelihood finite


@dataclass
class GMMOutput:
    mean: Tensor  # (..., M, T_f, 2) positions in the agent's frame
    sigma: Tensor  # (..., M, T_f, 2)
    logits: Tensor  # (..., M) mode scores; softmax gives probabilities

    @property
    def probs(self) -> Tensor:
        return torch.softmax(self.logits, dim=-1)


class GMMDecoder(nn.Module):
    def __init__(self, hidden_dim: int, modes: int, future_steps: int) -> None:
        super().__init__()
        self.m, self.t = modes, future_steps
        self.traj = mlp([hidden_dim, 2 * hidden_dim, modes * future_steps * 4])
        self.score = mlp([hidden_dim, hidden_dim, modes])

    def forward(self, latent: Tensor) -> GMMOutput:
        out = self.traj(latent).view(*latent.shape[:-1], self.m, self.t, 4)
        sigma = F.softplus(out[..., 2:]) + MIN_SIGMA
        return GMMOutput(out[..., :2], sigma, self.score(latent))
