"""MTR-style motion decoder (after Shi et al., MTR / MTR++), scaled to this project's encoder.

One query per intention point: the K-means centres of ground-truth endpoints in the agent's frame,
computed from the offline dataset before training and kept as a buffer, so a checkpoint carries
them. The queries attend to the scene tokens (query-centric keys, as in the encoder), to each
other, and are refined layer by layer: each layer predicts a GMM and its predicted endpoints are
embedded back into the queries. Training supervises every layer on the mode whose intention point
is nearest the true endpoint (MTR's assignment), with the same Gaussian likelihood and mode
cross-entropy as our GMM loss.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from common.config import Config
from learner.losses import gmm_loss
from learner.models.context import AttentionDecoder, QueryBlock, SceneContext, TrajectoryHead
from learner.models.encoder import POSE_SCALE, mlp
from learner.models.gmm import GMMOutput


def kmeans(points: np.ndarray, k: int, iterations: int = 25, seed: int = 0) -> np.ndarray:
    """Lloyd's k-means with k-means++ seeding: (N, 2) -> (k, 2) centres."""
    rng = np.random.default_rng(seed)
    if len(points) < k:
        raise ValueError(f"k-means needs at least {k} points, got {len(points)}")
    centres = [points[rng.integers(len(points))]]
    for _ in range(k - 1):
        d2 = np.min(((points[:, None] - np.array(centres)[None]) ** 2).sum(-1), axis=1)
        centres.append(points[rng.choice(len(points), p=d2 / d2.sum())])
    c = np.array(centres, dtype=np.float64)
    for _ in range(iterations):
        label = ((points[:, None] - c[None]) ** 2).sum(-1).argmin(1)
        c = np.array([points[label == j].mean(0) if (label == j).any() else c[j] for j in range(k)])
    return c


def last_valid(target: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Each agent's last valid future position (..., 2) and whether it has one (...,)."""
    t = valid.shape[-1]
    steps = torch.arange(t, device=valid.device).expand_as(valid)
    idx = torch.where(valid.bool(), steps, torch.full_like(steps, -1)).max(-1).values
    end = target.gather(-2, idx.clamp(min=0)[..., None, None].expand(*idx.shape, 1, 2)).squeeze(-2)
    return end, idx >= 0


class MTRDecoder(AttentionDecoder):
    label = "MTR"
    intentions: Tensor

    def __init__(self, cfg: Config) -> None:
        super().__init__()
        m, d = cfg.model, cfg.model.hidden_dim
        self.modes = m.modes
        self.register_buffer("intentions", torch.zeros(m.modes, 2))  # persistent: in every checkpoint
        self.intent_mlp = mlp([2, d, d])
        self.agent_proj = nn.Linear(d, d)
        self.pe = mlp([4, 64, d])
        self.blocks = nn.ModuleList(QueryBlock(d, m.attention_heads, m.ffn_dim) for _ in range(m.decoder_layers))
        self.heads = nn.ModuleList(
            TrajectoryHead(d, cfg.observation.future_steps, cfg.scenario.dt) for _ in range(m.decoder_layers)
        )
        self.refine = mlp([2, d, d])

    def set_intentions(self, points: np.ndarray) -> None:
        if points.shape != (self.modes, 2):
            raise ValueError(f"intention points must be ({self.modes}, 2), got {points.shape}")
        self.intentions.copy_(torch.as_tensor(points, dtype=torch.float32))

    def stages(self, latent: Tensor, anchor: Tensor, ctx: SceneContext, tokens: Tensor) -> list[GMMOutput]:
        b, a, d = latent.shape
        kv, key_mask = ctx.keys_for(tokens, self.pe)
        kv, key_mask = kv.reshape(b * a, -1, d), key_mask.reshape(b * a, -1)
        q = self.intent_mlp(self.intentions / POSE_SCALE)[None] + self.agent_proj(latent).reshape(b * a, 1, d)
        outs = []
        for block, head in zip(self.blocks, self.heads, strict=True):
            q = block(q, kv, key_mask)
            out = head(q.view(b, a, self.modes, d), anchor)
            outs.append(out)
            # the refinement sees where this layer ended, not how to move it (MTR detaches too)
            q = q + self.refine(out.mean[..., -1, :].detach().reshape(b * a, self.modes, 2) / POSE_SCALE)
        return outs

    def loss(
        self, latent: Tensor, anchor: Tensor, target: Tensor, valid: Tensor, ctx: SceneContext, tokens: Tensor
    ) -> tuple[Tensor, GMMOutput]:
        """Mean over layers of the GMM loss on the intention nearest the true endpoint."""
        outs = self.stages(latent, anchor, ctx, tokens)
        end, _ = last_valid(target, valid)
        best = torch.cdist(end.reshape(-1, 2), self.intentions).argmin(-1).view(end.shape[:-1])
        losses = [gmm_loss(out, target, valid, best)[0] for out in outs]
        return torch.stack(losses).mean(), outs[-1]
