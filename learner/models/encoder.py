"""Scene encoder f_theta: agent GRU, polyline MLP + max-pool, query-centric attention layers.

Attention follows the paper: Q^i = h^i, K^ij = V^ij = h^j + e^ij with e^ij = PE(dx, dy, dheading)
of token j in token i's frame. Computing W_k (h_j + e_ij) for every pair costs O(T^2 D^2). Two
exact rewrites make it cheap: projections are linear, so q_i . W_k (h_j + e_ij) = q_i . k_j +
(W_k^T q_i) . e_ij and sum_j a_ij W_v (h_j + e_ij) = sum_j a_ij v_j + W_v sum_j a_ij e_ij; and PE
ends in a linear layer, e_ij = W_2 g_ij + b_2 with g_ij only P = 64 wide, so e is never built and
every pair term costs O(T^2 P). The weight products W_k^T W_2 and W_v W_2 (O(D^2 P), no token
dimension) are folded per call while training and once per weight version for frozen weights.
`naive_attention` keeps the direct form for the tests.

Only tokens valid in some sample of the batch are encoded: an invalid token is no key to anyone
and its output is zero, so dropping it changes nothing but the cost. At batch one (an actor's
decision) that skips the padding, about a third of the tokens of a typical observation.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from common.config import ModelConfig

AGENT_DIM = 8
MAP_DIM = 6
POSE_SCALE = 20.0  # metres; relative offsets are divided by it before the PE network


def mlp(sizes: list[int], last_act: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or last_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def rows(layers: nn.Module, x: Tensor) -> Tensor:
    """`layers` on x (..., F) as one (N, F) matrix: the same products (a linear layer folds the
    leading dimensions itself), but exported as ONNX `Gemm`, whose bias ONNX Runtime adds inside
    the product instead of in a pass of its own over the (T, T, P) pair or (P, W, D) point features."""
    out = layers(x.reshape(-1, x.shape[-1]))
    return out.view(*x.shape[:-1], out.shape[-1])


def pose_features(rel_pose: Tensor) -> Tensor:
    """(..., 3) dx, dy, dheading -> (..., 4) scaled offsets and heading as cos/sin."""
    return torch.cat([rel_pose[..., :2] / POSE_SCALE, torch.cos(rel_pose[..., 2:]), torch.sin(rel_pose[..., 2:])], -1)


class QueryCentricAttention(nn.Module):
    """Multi-head attention with keys and values h_j + e_ij (pre-norm residual block with FFN)."""

    def __init__(self, d: int, heads: int, ffn: int) -> None:
        super().__init__()
        if d % heads:
            raise ValueError(f"hidden_dim {d} must be divisible by attention_heads {heads}")
        self.h, self.dh = heads, d // heads
        self.q, self.k, self.v, self.o = (nn.Linear(d, d) for _ in range(4))
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.ffn = nn.Sequential(nn.Linear(d, ffn), nn.ReLU(), nn.Linear(ffn, d))
        self._folded: tuple[tuple[tuple[int, int], ...], tuple[Tensor, Tensor, Tensor, Tensor, Tensor]] | None = None

    def attend(self, x: Tensor, g: Tensor, pe_out: nn.Linear, key_mask: Tensor, dense: bool = False) -> Tensor:
        """x (B, T, D) tokens; pair encodings e = pe_out(g) with g (B, T, T, P); key_mask (B, T);
        `dense`: every key is valid, so masking is skipped."""
        b, t, d = x.shape
        w_qkv, b_qkv, k_pe, v_pe, v_bias = self.pair_weights(pe_out)
        # one projection for q, k, v; q comes out already divided by sqrt(dh)
        q, k, v = F.linear(x, w_qkv, b_qkv).view(b, t, 3, self.h, self.dh).permute(2, 0, 3, 1, 4)
        # (W_k^T q_i) . e_ij = q_i . (W_k W_2) g_ij + q_i . (W_k b_2); the last term is the same for
        # every key j of query i, so softmax cancels it; k's bias is already inside k_j
        # the pair terms are batched products over queries i, (H, P) x (P, T) and (H, T) x (T, P),
        # which is what torch's einsum runs; written out, ONNX Runtime runs them as GEMMs too
        pair = (q @ k_pe).transpose(1, 2) @ g.transpose(-1, -2)  # (B, T_i, H, T_j)
        logits = (q @ k.transpose(-1, -2)).add_(pair.transpose(1, 2))
        if not dense:
            logits = logits.masked_fill(~key_mask[:, None, None, :], float("-inf"))
        a = torch.softmax(logits, dim=-1)
        if not dense:
            a = torch.nan_to_num(a)  # a query with no valid key (padding) attends to nothing
        # W_v sum_j a_ij e_ij = (W_v W_2) sum_j a_ij g_ij + (W_v b_2) sum_j a_ij, and sum_j a_ij = 1
        # wherever the output is kept (a query with no valid key is a padded token, zeroed after)
        out = (a @ v).add_((a.transpose(1, 2) @ g).transpose(1, 2) @ v_pe).add_(v_bias[:, None, :])
        return self.o(out.transpose(1, 2).reshape(b, t, d))

    def pair_weights(self, pe_out: nn.Linear) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """[W_q / sqrt(dh); W_k; W_v] (3 D, D) and its bias, W_k W_2 (H, dh, P), W_v W_2 (H, P, dh),
        W_v b_2 (H, dh).

        Frozen weights (an actor's, no gradient) fold once per weight version: the key is each
        tensor's storage and in-place version counter, which `load_state_dict` and optimiser
        steps advance."""
        tensors = [self.q.weight, self.q.bias, self.k.weight, self.k.bias, self.v.weight, self.v.bias]
        tensors += [pe_out.weight, pe_out.bias]
        # traced for export, the folds must stay operations on the weights, not cached constants
        frozen = not (torch.is_grad_enabled() and any(t.requires_grad for t in tensors)) and not torch.jit.is_tracing()
        key = weights_version(tensors)
        if frozen and self._folded is not None and self._folded[0] == key:
            return self._folded[1]
        d, scale = self.k.weight.shape[1], 1.0 / math.sqrt(self.dh)
        wk = self.k.weight.view(self.h, self.dh, d)  # per-head rows of W_k
        wv = self.v.weight.view(self.h, self.dh, d)
        folded = (
            torch.cat([self.q.weight * scale, self.k.weight, self.v.weight]),
            torch.cat([self.q.bias * scale, self.k.bias, self.v.bias]),
            torch.einsum("hde,ep->hdp", wk, pe_out.weight),
            torch.einsum("hde,ep->hpd", wv, pe_out.weight),
            wv @ pe_out.bias,
        )
        self._folded = (key, folded) if frozen else None
        return folded

    def forward(self, x: Tensor, g: Tensor, pe_out: nn.Linear, key_mask: Tensor, dense: bool = False) -> Tensor:
        x = x + self.attend(self.norm1(x), g, pe_out, key_mask, dense)
        x = x + self.ffn(self.norm2(x))
        return x if dense else x * key_mask[..., None]


def naive_attention(layer: QueryCentricAttention, x: Tensor, e: Tensor, key_mask: Tensor) -> Tensor:
    """The direct O(T^2 D^2) form of `QueryCentricAttention.attend` (reference for tests)."""
    b, t, d = x.shape
    kv_in = x[:, None, :, :] + e  # (B, Tq, Tk, D): h_j + e_ij
    q = layer.q(x).view(b, t, layer.h, layer.dh)
    k = layer.k(kv_in).view(b, t, t, layer.h, layer.dh)
    v = layer.v(kv_in).view(b, t, t, layer.h, layer.dh)
    logits = torch.einsum("bihd,bijhd->bhij", q, k) / math.sqrt(layer.dh)
    logits = logits.masked_fill(~key_mask[:, None, None, :], float("-inf"))
    a = torch.nan_to_num(torch.softmax(logits, dim=-1))
    out = torch.einsum("bhij,bijhd->bihd", a, v).reshape(b, t, d)
    return layer.o(out)


class SceneEncoder(nn.Module):
    """f_theta: observation -> token encodings z (B, N_a + N_m, D); agent tokens first."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.agent_in = mlp([AGENT_DIM, d], last_act=True)
        self.agent_gru = nn.GRUCell(d, d)
        self.map_mlp = mlp([MAP_DIM, d, d])
        self.pe = mlp([4, 64, d])
        self.layers = nn.ModuleList(
            QueryCentricAttention(d, cfg.attention_heads, cfg.ffn_dim) for _ in range(cfg.attention_layers)
        )
        self.norm = nn.LayerNorm(d)

    def encode_agents(self, agents: Tensor, mask: Tensor) -> Tensor:
        """Masked GRU over history: invalid steps leave the hidden state unchanged.

        Because they do, the masked recurrence equals a plain GRU over each agent's valid steps
        moved to the front in time order, so every agent's history runs in one fused recurrent
        call (the GRUCell's own weights) instead of a Python loop over steps; the state after the
        last valid step is the encoding, zero for an agent never seen."""
        b, n, t, _ = agents.shape
        m = mask.reshape(b * n, t)
        lengths = m.sum(1)
        steps = int(lengths.max()) if m.numel() else 0
        if steps == 0:
            return agents.new_zeros(b, n, self.agent_gru.hidden_size)
        history = valid_steps_first(agents.reshape(b * n, t, -1), m, steps)
        last = self.agent_states(history, (lengths - 1).clamp(min=0))
        return torch.where(lengths[:, None] > 0, last, torch.zeros_like(last)).view(b, n, -1)

    def agent_states(self, history: Tensor, last: Tensor) -> Tensor:
        """(A, S, 8) histories with their valid steps first, (A,) index of each one's last valid
        step -> (A, D) the GRU state there."""
        cell = self.agent_gru
        x = self.agent_in(history)
        weights = [cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh]
        out, _ = torch.gru(x, x.new_zeros(1, x.shape[0], cell.hidden_size), weights, True, 1, 0.0, False, False, True)
        return out.gather(1, last[:, None, None].expand(-1, 1, out.shape[2]))[:, 0]

    def encode_polylines(self, polylines: Tensor, mask: Tensor) -> Tensor:
        """Max-pooled point features of the valid points; zero for a polyline with none."""
        pooled = rows(self.map_mlp, polylines).masked_fill_(~mask[..., None], float("-inf")).amax(dim=-2)
        return torch.where(mask.any(-1, keepdim=True), pooled, torch.zeros_like(pooled))

    def attend(self, h: Tensor, rel_pose: Tensor, kept_mask: Tensor, dense: bool) -> Tensor:
        """The attention layers and the last norm over kept tokens h (B, T, D) with relative poses
        (B, T, T, 3); `dense`: every one of them is valid (no masking)."""
        # PE = Linear -> ReLU -> Linear; only its hidden features g are built (see module doc)
        g = torch.relu_(rows(self.pe[0], pose_features(rel_pose)))
        pe_out = self.pe[2]
        assert isinstance(pe_out, nn.Linear)
        for layer in self.layers:
            h = layer(h, g, pe_out, kept_mask, dense)
        h = self.norm(h)
        return h if dense else h * kept_mask[..., None]

    def forward(
        self,
        agents: Tensor,
        agents_mask: Tensor,
        polylines: Tensor,
        polylines_mask: Tensor,
        rel_pose: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """Returns (z, token_mask); z of invalid tokens is zero."""
        amask, pmask = agents_mask.bool(), polylines_mask.bool()
        token_mask, rows_a, rows_p, keep = kept_tokens(amask, pmask)
        h = torch.cat(
            [
                self.encode_agents(agents[:, rows_a], amask[:, rows_a]),
                self.encode_polylines(polylines[:, rows_p], pmask[:, rows_p]),
            ],
            1,
        )
        kept_mask = token_mask[:, keep]
        dense = bool(kept_mask.all())  # an actor's single observation: every kept token is valid
        if not dense:
            h = h * kept_mask[..., None]
        h = self.attend(h, pair_rows(rel_pose, keep), kept_mask, dense)
        z = h.new_zeros(h.shape[0], token_mask.shape[1], h.shape[2]).index_copy(1, keep, h)
        return z, token_mask


def weights_version(tensors: Iterable[Tensor]) -> tuple[tuple[int, int], ...]:
    """Each tensor's storage and in-place version counter: what `load_state_dict` and optimiser
    steps advance, so anything derived from frozen weights is rebuilt when this changes."""
    return tuple((t.data_ptr(), t._version) for t in tensors)


def kept_tokens(agents_mask: Tensor, polylines_mask: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(B, T) token mask (agents present now, polylines with a valid point), and the agent rows,
    polyline rows and token indices valid in some sample of the batch."""
    present, mapped = agents_mask[..., -1], polylines_mask.any(-1)
    token_mask = torch.cat([present, mapped], dim=1)
    rows_a, rows_p = present.any(0).nonzero()[:, 0], mapped.any(0).nonzero()[:, 0]
    return token_mask, rows_a, rows_p, torch.cat([rows_a, rows_p + agents_mask.shape[1]])


def pair_rows(rel_pose: Tensor, keep: Tensor) -> Tensor:
    """(B, T, T, 3) relative poses of the tokens `keep` among themselves."""
    return rel_pose.index_select(1, keep).index_select(2, keep)  # a third of fancy indexing's time


def valid_steps_first(history: Tensor, mask: Tensor, steps: int) -> Tensor:
    """(A, T, F) histories with their valid steps (mask (A, T)) moved to the front in time order,
    cut to the first `steps`."""
    if bool(mask.all()):  # every agent seen throughout, as most are: nothing to move
        return history[:, :steps]
    order = torch.sort((~mask).to(torch.uint8), dim=1, stable=True).indices[:, :steps]
    return history.gather(1, order[..., None].expand(-1, -1, history.shape[-1]))


class DenseEncoder(nn.Module):
    """`SceneEncoder` on one observation's valid tokens, with no data-dependent control flow: the
    graph an inference runtime compiles (`learner.models.onnx_encoder`). Inputs: the present
    agents' histories, valid steps first, and each one's last valid step; the polylines with a
    valid point and their point masks; the kept tokens' relative poses (1, T, T, 3)."""

    def __init__(self, encoder: SceneEncoder) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(
        self, history: Tensor, last: Tensor, polylines: Tensor, polylines_mask: Tensor, rel_pose: Tensor
    ) -> Tensor:
        e = self.encoder
        h = torch.cat([e.agent_states(history, last), e.encode_polylines(polylines, polylines_mask)])[None]
        return e.attend(h, rel_pose, polylines_mask.new_ones(()), True)
