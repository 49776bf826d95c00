"""What the attention-based predictors (MTR-style, GameFormer-style) decode from: the encoder's
tokens plus the relative poses between them, and the cross-attention block they share."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor, nn

from learner.models.decoder import TrajectoryBasis
from learner.models.encoder import mlp, pose_features
from learner.models.gmm import GMMOutput


@dataclass
class SceneContext:
    z: Tensor
    """(B, T, D) token encodings from f_theta (agents first, then polylines)."""
    mask: Tensor
    """(B, T) valid tokens."""
    rel_pose: Tensor
    """(B, T, T, 3) pose (dx, dy, dheading) of token j in the frame of token i."""
    inputs: dict[str, Tensor] | None = None
    """The model inputs it was encoded from (the map prior reads their lanes)."""

    def keys_for(self, tokens: Tensor, pe: nn.Module) -> tuple[Tensor, Tensor]:
        """Keys/values z_j + PE(pose of j in agent a's frame) for agents `tokens` (B, A):
        (B, A, T, D), and the key mask (B, A, T). Query-centric, like the encoder."""
        b, a = tokens.shape
        idx = tokens[..., None, None].expand(b, a, *self.rel_pose.shape[2:])
        rel = self.rel_pose.gather(1, idx)  # (B, A, T, 3)
        kv = self.z[:, None] + pe(pose_features(rel))
        return kv, self.mask[:, None].expand(b, a, -1)


class QueryBlock(nn.Module):
    """Mode queries of each agent: cross-attention to keys, self-attention among the modes, FFN."""

    def __init__(self, d: int, heads: int, ffn: int) -> None:
        super().__init__()
        self.cross = nn.MultiheadAttention(d, heads, batch_first=True)
        self.self_attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.ffn = nn.Sequential(nn.Linear(d, ffn), nn.ReLU(), nn.Linear(ffn, d))

    def forward(self, q: Tensor, kv: Tensor, key_mask: Tensor) -> Tensor:
        """q (N, M, D), kv (N, K, D), key_mask (N, K) True where valid."""
        # a row with no valid key (a scene with no valid token) would give NaN: let it attend to
        # everything instead; no loss or planner reads a padded agent's prediction
        pad = ~key_mask & key_mask.any(-1, keepdim=True)
        h = self.n1(q)
        q = q + self.cross(h, kv, kv, key_padding_mask=pad, need_weights=False)[0]
        h = self.n2(q)
        q = q + self.self_attn(h, h, h, need_weights=False)[0]
        return q + self.ffn(self.n3(q))


class TrajectoryHead(nn.Module):
    """Per mode query: a smooth trajectory on the agent's anchor, decoded from polynomial
    coefficients as in `GMMDecoder`, and a score."""

    def __init__(self, d: int, future_steps: int, dt: float) -> None:
        super().__init__()
        self.basis = TrajectoryBasis(future_steps, dt)
        self.traj = mlp([d, 2 * d, self.basis.outputs])
        self.score = mlp([d, d, 1])

    def forward(self, q: Tensor, anchor: Tensor) -> GMMOutput:
        """q (..., M, D), anchor (..., R, K, 2) -> GMMOutput (..., M, T_f, 2)."""
        return self.basis(self.traj(q), anchor, self.score(q).squeeze(-1))


class AttentionDecoder(nn.Module):
    """An f_phi that attends to the scene and predicts in stages (refinement layers, reasoning
    levels); the prediction is the last stage. Subclasses implement `stages` and `loss`."""

    label = "attention"
    modes: int
    heads: nn.ModuleList
    """One TrajectoryHead per stage."""

    def stages(self, latent: Tensor, anchor: Tensor, ctx: SceneContext, tokens: Tensor) -> list[GMMOutput]:
        raise NotImplementedError

    def forward(
        self, latent: Tensor, anchor: Tensor, ctx: SceneContext | None = None, tokens: Tensor | None = None
    ) -> GMMOutput:
        """latent (B, A, D), anchor (B, A, R, K, 2) (`learner.models.anchor`), tokens (B, A) the
        agents' token indices."""
        if ctx is None or tokens is None:
            raise ValueError(f"the {self.label} decoder attends to the scene: pass ctx and tokens")
        if tokens.shape[1] == 0:  # no tracked agent this step: torch's attention refuses an empty batch
            return self.heads[-1](latent.new_zeros(latent.shape[0], 0, self.modes, latent.shape[-1]), anchor)
        return self.stages(latent, anchor, ctx, tokens)[-1]
