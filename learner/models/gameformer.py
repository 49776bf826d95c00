"""GameFormer-style motion decoder (after Huang et al., GameFormer), scaled to this project's encoder.

Level-k reasoning: at level 0 every agent's mode queries attend to the scene tokens alone and
predict a GMM independently; at each higher level k they also attend to the other agents'
level-(k-1) predicted futures (each agent's modes embedded and weighted by its mode
probabilities, keyed by that agent's pose in this agent's frame). Every level is supervised with
the GMM loss (GameFormer's level-wise training); the last level is the prediction.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from common.config import Config
from learner.losses import gmm_loss
from learner.models.context import AttentionDecoder, QueryBlock, SceneContext, TrajectoryHead
from learner.models.encoder import POSE_SCALE, mlp, pose_features
from learner.models.gmm import GMMOutput


class GameFormerDecoder(AttentionDecoder):
    label = "GameFormer"

    def __init__(self, cfg: Config) -> None:
        super().__init__()
        m, d = cfg.model, cfg.model.hidden_dim
        self.modes, steps = m.modes, cfg.observation.future_steps
        self.mode_queries = nn.Parameter(0.02 * torch.randn(m.modes, d))
        self.agent_proj = nn.Linear(d, d)
        self.pe = mlp([4, 64, d])
        self.pe_agents = mlp([4, 64, d])
        self.future = mlp([2 * steps, d, d])
        self.blocks = nn.ModuleList(QueryBlock(d, m.attention_heads, m.ffn_dim) for _ in range(m.decoder_layers))
        self.heads = nn.ModuleList(TrajectoryHead(d, steps, cfg.scenario.dt) for _ in range(m.decoder_layers))

    def stages(self, latent: Tensor, anchor: Tensor, ctx: SceneContext, tokens: Tensor) -> list[GMMOutput]:
        b, a, d = latent.shape
        kv, key_mask = ctx.keys_for(tokens, self.pe)  # (B, A, T, D)
        # the agents' poses in each other's frames and which of them exist, for the interaction keys
        rows = tokens[..., None].expand(b, a, ctx.rel_pose.shape[2])
        rel = ctx.rel_pose.gather(1, rows[..., None].expand(*rows.shape, 3))  # (B, A, T, 3)
        rel_agents = rel.gather(2, tokens[:, None, :, None].expand(b, a, a, 3))  # (B, A, A, 3)
        present = ctx.mask.gather(1, tokens)  # (B, A)
        others = present[:, None, :] & ~torch.eye(a, dtype=torch.bool, device=tokens.device)[None]
        q = self.mode_queries[None] + self.agent_proj(latent).reshape(b * a, 1, d)
        outs: list[GMMOutput] = []
        for level, (block, head) in enumerate(zip(self.blocks, self.heads, strict=True)):
            keys, mask = kv, key_mask
            if level > 0:
                prev = outs[-1]
                traj = self.future(prev.mean.flatten(-2) / POSE_SCALE)  # (B, A, M, D), each agent's own frame
                fut = (prev.probs[..., None] * traj).sum(-2)  # (B, A, D)
                inter = fut[:, None] + self.pe_agents(pose_features(rel_agents))  # (B, A, A, D)
                keys, mask = torch.cat([kv, inter], 2), torch.cat([key_mask, others], 2)
            q = block(q, keys.reshape(b * a, -1, d), mask.reshape(b * a, -1))
            outs.append(head(q.view(b, a, self.modes, d), anchor))
        return outs

    def loss(
        self, latent: Tensor, anchor: Tensor, target: Tensor, valid: Tensor, ctx: SceneContext, tokens: Tensor
    ) -> tuple[Tensor, GMMOutput]:
        """Mean over levels of the GMM loss (positive mode: the closest to the ground truth)."""
        outs = self.stages(latent, anchor, ctx, tokens)
        return torch.stack([gmm_loss(out, target, valid)[0] for out in outs]).mean(), outs[-1]
