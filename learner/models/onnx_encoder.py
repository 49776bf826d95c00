"""f_theta at batch one through ONNX Runtime: the actors' encoder (`model.inference: onnx`).

`DenseEncoder`'s graph (`learner.models.frozen_graph`: exported once per model size, refilled
with each weight version). Tokens are selected, and histories ordered, in torch, exactly as
`SceneEncoder.forward` does; `tests/test_inference.py` holds both runtimes to the textbook
encoder within 1e-4.
"""

from __future__ import annotations

import inspect
from pathlib import Path

import onnx
import torch
from torch import Tensor

from learner.models import encoder as encoder_module
from learner.models.encoder import (
    AGENT_DIM,
    MAP_DIM,
    DenseEncoder,
    SceneEncoder,
    kept_tokens,
    pair_rows,
    valid_steps_first,
)
from learner.models.frozen_graph import FrozenGraph, GraphSpec, cached_graph

INPUTS = ("history", "last", "polylines", "polylines_mask", "rel_pose")


class OnnxEncoder:
    """`SceneEncoder.forward` on one observation, through ONNX Runtime, with `encoder`'s current
    weights: a weight change (`load_state_dict`, an optimiser step) is seen on the next call."""

    def __init__(self, encoder: SceneEncoder, cache_dir: Path | None = None) -> None:
        self.encoder = encoder
        self.frozen = FrozenGraph(encoder_spec(encoder), cache_dir)

    def __call__(
        self, agents: Tensor, agents_mask: Tensor, polylines: Tensor, polylines_mask: Tensor, rel_pose: Tensor
    ) -> tuple[Tensor, Tensor]:
        if agents.shape[0] != 1:
            raise ValueError(f"the ONNX encoder runs one observation at a time, got a batch of {agents.shape[0]}")
        amask, pmask = agents_mask.bool(), polylines_mask.bool()
        token_mask, rows_a, rows_p, keep = kept_tokens(amask, pmask)
        if not len(rows_a) or not len(rows_p):  # the graph's shapes need one token of each kind
            return self.encoder(agents, agents_mask, polylines, polylines_mask, rel_pose)  # type: ignore[no-any-return]
        m = amask[0, rows_a]
        lengths = m.sum(1)
        (h,) = self.frozen(
            valid_steps_first(agents[0, rows_a], m, int(lengths.max())),
            lengths - 1,
            polylines[0, rows_p],
            pmask[0, rows_p],
            pair_rows(rel_pose, keep),
        )
        z = agents.new_zeros(1, token_mask.shape[1], h.shape[-1])
        return z.index_copy_(1, keep, h), token_mask


def encoder_spec(encoder: SceneEncoder) -> GraphSpec:
    """`DenseEncoder` on a small observation, every size but the weights' dynamic."""

    def example() -> tuple[Tensor, ...]:
        g = torch.Generator().manual_seed(0)
        agents, steps, points = 3, 4, 5
        return (
            torch.randn(agents, steps, AGENT_DIM, generator=g),
            torch.tensor([steps - 1, 0, 2]),
            torch.randn(2, points, MAP_DIM, generator=g),
            torch.ones(2, points, dtype=torch.bool),
            torch.randn(1, agents + 2, agents + 2, 3, generator=g),
        )

    heads = [getattr(layer, "h", 0) for layer in encoder.layers]
    return GraphSpec(
        name="encoder",
        module=DenseEncoder(encoder),
        example=example,
        inputs=INPUTS,
        outputs=("z",),
        dynamic_axes={
            "history": {0: "agents", 1: "steps"},
            "last": {0: "agents"},
            "polylines": {0: "polylines", 1: "points"},
            "polylines_mask": {0: "polylines", 1: "points"},
            "rel_pose": {1: "tokens", 2: "tokens"},
        },
        source=str(heads) + inspect.getsource(encoder_module),
    )


def encoder_graph(encoder: SceneEncoder, cache_dir: Path | None = None) -> onnx.ModelProto:
    """`DenseEncoder`'s ONNX graph for `encoder`'s sizes, read from `cache_dir` when exported there."""
    return cached_graph(encoder_spec(encoder), cache_dir)
