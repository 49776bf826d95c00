"""GMM trajectory decoder f_phi: a latent (z or belief b) -> M modes x T_f x (x, y, sigma_x, sigma_y) + logits."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from learner.models.encoder import mlp

MIN_SIGMA = 0.05  # metres; keeps the Gaussian log-likelihood finite
RESIDUAL_SCALE = 5.0  # metres per unit of network output
SIGMA_SCALE = 2.0  # metres per unit of the softplus output


@dataclass
class GMMOutput:
    mean: Tensor  # (..., M, T_f, 2) positions in the agent's frame
    sigma: Tensor  # (..., M, T_f, 2)
    logits: Tensor  # (..., M) mode scores; softmax gives probabilities

    @property
    def probs(self) -> Tensor:
        return torch.softmax(self.logits, dim=-1)


def anchored_gmm(out: Tensor, speed: Tensor, times: Tensor, logits: Tensor) -> GMMOutput:
    """Network outputs (..., M, T_f, 4) as residuals on the constant-velocity anchor of agents with
    `speed` (...,) at `times` (T_f,) -> means (metres) and sigmas of each mode, with `logits`."""
    zero = torch.zeros_like(speed)[..., None].expand(*speed.shape, len(times))
    anchor = torch.stack([speed[..., None] * times, zero], -1)[..., None, :, :]
    mean = anchor + RESIDUAL_SCALE * out[..., :2]
    sigma = SIGMA_SCALE * F.softplus(out[..., 2:]) + MIN_SIGMA
    return GMMOutput(mean, sigma, logits)


class GMMDecoder(nn.Module):
    """Modes are residuals on a constant-velocity anchor: the agent driving straight ahead at its
    current speed, in its own frame. Without the anchor an 8 s horizon means regressing positions
    of up to ~200 m from scratch; with it the network learns turns, braking and yielding."""

    times: Tensor

    def __init__(self, hidden_dim: int, modes: int, future_steps: int, dt: float) -> None:
        super().__init__()
        self.m, self.t = modes, future_steps
        self.traj = mlp([hidden_dim, 2 * hidden_dim, modes * future_steps * 4])
        self.score = mlp([hidden_dim, hidden_dim, modes])
        self.register_buffer("times", dt * torch.arange(1, future_steps + 1, dtype=torch.float32), persistent=False)

    def forward(self, latent: Tensor, speed: Tensor, ctx: object = None, tokens: Tensor | None = None) -> GMMOutput:
        """latent (..., D), speed (...,) m/s along the agent's heading; an agent's latent alone is
        enough (the scene context and token indices the attention decoders take are ignored)."""
        out = self.traj(latent).view(*latent.shape[:-1], self.m, self.t, 4)
        return anchored_gmm(out, speed, self.times, self.score(latent))

    def loss(
        self, latent: Tensor, speed: Tensor, target: Tensor, valid: Tensor, ctx: object, tokens: Tensor
    ) -> tuple[Tensor, GMMOutput]:
        from learner.losses import gmm_loss  # losses imports this module

        out = self(latent, speed)
        return gmm_loss(out, target, valid)[0], out
