"""GMM trajectory decoder f_phi: a latent (z or belief b) -> M modes x T_f x (x, y, sigma_x, sigma_y) + logits."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from learner.losses import gmm_loss
from learner.models.anchor import interpolation
from learner.models.encoder import mlp
from learner.models.gmm import GMMOutput

MIN_SIGMA = 0.05  # metres; keeps the Gaussian log-likelihood finite
RESIDUAL_SCALE = 5.0  # metres per unit of network output
SIGMA_SCALE = 2.0  # metres per unit of the softplus output
BASIS_DEGREE = 7
"""Degree of the Bernstein polynomials trajectories are decoded in. 7 bends enough for a 90-degree
turn followed by a straight within 8 s; a step-to-step zig-zag is not expressible at all."""


def bernstein(degree: int, steps: int) -> Tensor:
    """(steps, degree + 1) Bernstein basis b_k(tau) = C(n, k) tau^k (1 - tau)^(n - k) at tau = t / steps,
    t = 1..steps."""
    tau = torch.arange(1, steps + 1, dtype=torch.float64)[:, None] / steps
    k = torch.arange(degree + 1, dtype=torch.float64)
    binom = torch.tensor([math.comb(degree, int(i)) for i in k], dtype=torch.float64)
    return (binom * tau**k * (1 - tau) ** (degree - k)).float()


class TrajectoryBasis(nn.Module):
    """Decodes a mode from polynomial coefficients: the position residual on the agent's anchor
    (`learner.models.anchor`), and the log-scale of sigma, are each a degree-`BASIS_DEGREE`
    Bernstein polynomial of time. The residual has no b_0 term, so every mode starts at the agent's
    current position, and the path is smooth by construction (independent per-step offsets zig-zag)."""

    position: Tensor
    scale: Tensor
    anchor_weights: Tensor

    def __init__(self, future_steps: int, dt: float, degree: int = BASIS_DEGREE) -> None:
        super().__init__()
        basis = bernstein(degree, future_steps)
        self.degree = degree
        self.register_buffer("position", basis[:, 1:].contiguous(), persistent=False)
        self.register_buffer("scale", basis, persistent=False)
        self.register_buffer("anchor_weights", interpolation(future_steps, dt), persistent=False)

    @property
    def outputs(self) -> int:
        """Coefficients per mode: degree for each position axis, degree + 1 for each sigma axis."""
        return 2 * self.degree + 2 * (self.degree + 1)

    def forward(self, coef: Tensor, anchor: Tensor, logits: Tensor) -> GMMOutput:
        """coef (..., M, outputs), anchor (..., R, K, 2) the points of the agent's anchor (R = 1:
        every mode a residual on it), logits (..., M)."""
        n = self.degree
        pos = coef[..., : 2 * n].unflatten(-1, (n, 2))
        sig = coef[..., 2 * n :].unflatten(-1, (n + 1, 2))
        path = torch.einsum("tk,...rkc->...rtc", self.anchor_weights, anchor)
        mean = path + RESIDUAL_SCALE * torch.einsum("tk,...kc->...tc", self.position, pos)
        sigma = SIGMA_SCALE * F.softplus(torch.einsum("tk,...kc->...tc", self.scale, sig)) + MIN_SIGMA
        return GMMOutput(mean, sigma, logits)


class GMMDecoder(nn.Module):
    """Modes are residuals on an anchor: the agent keeping its current speed straight ahead, in its
    own frame (`learner.models.anchor`). Without one an 8 s horizon means regressing
    positions of up to ~200 m from scratch; with it the network learns turns, braking and yielding.
    A mode is 30 polynomial coefficients, so the capacity sits in two hidden layers 4 D wide."""

    def __init__(self, hidden_dim: int, modes: int, future_steps: int, dt: float) -> None:
        super().__init__()
        self.m = modes
        self.basis = TrajectoryBasis(future_steps, dt)
        self.traj = mlp([hidden_dim, 4 * hidden_dim, 4 * hidden_dim, modes * self.basis.outputs])
        self.score = mlp([hidden_dim, hidden_dim, modes])

    def forward(self, latent: Tensor, anchor: Tensor, ctx: object = None, tokens: Tensor | None = None) -> GMMOutput:
        """latent (..., D), anchor (..., R, K, 2); an agent's latent alone is enough (the scene context
        and token indices the attention decoders take are ignored)."""
        coef = self.traj(latent).view(*latent.shape[:-1], self.m, self.basis.outputs)
        return self.basis(coef, anchor, self.score(latent))

    def loss(
        self, latent: Tensor, anchor: Tensor, target: Tensor, valid: Tensor, ctx: object, tokens: Tensor
    ) -> tuple[Tensor, GMMOutput]:
        out = self(latent, anchor)
        return gmm_loss(out, target, valid)[0], out
