"""f_theta at batch one through ONNX Runtime: the actors' encoder (`model.inference: onnx`).

A decision's encoder is ~150 small operations on 66 tokens, so eager torch spends about half its
time between them; ONNX Runtime runs the same graph with its operations fused and their weights
pre-packed. The graph (`DenseEncoder`, exported once with `torch.onnx.export`) does not depend on
the weights: a new weight version is the same graph with its initializers refilled, a new
session in tens of milliseconds, so actors take each version from the learner with no restart
and no re-export. The exported graph is cached on disk, keyed by everything it depends on.

Tokens are selected, and histories ordered, in torch, exactly as `SceneEncoder.forward` does;
`tests/test_inference.py` holds both runtimes to the textbook encoder within 1e-4.
"""

from __future__ import annotations

import copy
import hashlib
import inspect
import json
import logging
import tempfile
import warnings
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import numpy_helper
from torch import Tensor

from common.files import write_atomically
from learner.models import encoder as encoder_module
from learner.models.encoder import (
    AGENT_DIM,
    MAP_DIM,
    DenseEncoder,
    SceneEncoder,
    kept_tokens,
    valid_steps_first,
    weights_version,
)

log = logging.getLogger(__name__)
OPSET = 18
INPUTS = ("history", "last", "polylines", "polylines_mask", "rel_pose")
PREFIX = "encoder."  # `DenseEncoder`'s name for the encoder's parameters


class OnnxEncoder:
    """`SceneEncoder.forward` on one observation, through ONNX Runtime, with `encoder`'s current
    weights: a weight change (`load_state_dict`, an optimiser step) is seen on the next call."""

    def __init__(self, encoder: SceneEncoder, cache_dir: Path | None = None) -> None:
        self.encoder = encoder
        self.graph = encoder_graph(encoder, cache_dir)
        self._session: ort.InferenceSession | None = None
        self._key: tuple[tuple[int, int], ...] = ()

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
        feed = {
            "history": valid_steps_first(agents[0, rows_a], m, int(lengths.max())),
            "last": lengths - 1,
            "polylines": polylines[0, rows_p],
            "polylines_mask": pmask[0, rows_p],
            "rel_pose": rel_pose[:, keep][:, :, keep],
        }
        (h,) = self.session().run(None, {k: np.ascontiguousarray(v.numpy()) for k, v in feed.items()})
        z = agents.new_zeros(1, token_mask.shape[1], h.shape[-1])
        return z.index_copy_(1, keep, torch.from_numpy(h)), token_mask

    def __getstate__(self) -> dict[str, object]:
        """Copies (`copy.deepcopy` of a model) build their own session."""
        return {**self.__dict__, "_session": None, "_key": ()}

    def session(self) -> ort.InferenceSession:
        """The session of the encoder's current weights, rebuilt when any of them changed (keyed
        by `weights_version`, as `pair_weights` folds)."""
        key = weights_version(self.encoder.parameters())
        if self._session is None or key != self._key:
            params = dict(self.encoder.named_parameters())
            for init in self.graph.graph.initializer:
                w = params[init.name.removeprefix(PREFIX)].detach().float().numpy()
                init.CopyFrom(numpy_helper.from_array(np.ascontiguousarray(w), init.name))
            options = ort.SessionOptions()
            options.intra_op_num_threads = options.inter_op_num_threads = 1  # one core per actor
            options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
            self._session = ort.InferenceSession(
                self.graph.SerializeToString(), options, providers=["CPUExecutionProvider"]
            )
            self._key = key
        return self._session


def encoder_graph(encoder: SceneEncoder, cache_dir: Path | None = None) -> onnx.ModelProto:
    """`DenseEncoder`'s ONNX graph for `encoder`'s sizes (weights: whatever it was exported
    with; `OnnxEncoder` refills them). Read from `cache_dir` when exported there before."""
    path = None if cache_dir is None else Path(cache_dir) / f"onnx-encoder-{graph_digest(encoder)}.onnx"
    if path is not None and path.exists():
        try:
            return checked(onnx.load(str(path)), encoder)
        except Exception as e:  # derived data: export again
            log.warning("re-exporting the ONNX encoder: %s unreadable (%s)", path, e)
    graph = checked(export(encoder), encoder)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(path, lambda tmp: onnx.save(graph, str(tmp)))
    return graph


def export(encoder: SceneEncoder) -> onnx.ModelProto:
    """Trace `DenseEncoder` on a small observation, every size but the weights' dynamic."""
    with torch.inference_mode(False):  # tracing needs tensors with version counters
        return _export(encoder)


def _export(encoder: SceneEncoder) -> onnx.ModelProto:
    dense = DenseEncoder(copy.deepcopy(encoder)).eval().requires_grad_(False)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        # distinct random weights: the exporter merges initializers with equal values (a fresh
        # model's LayerNorm weights are all ones), which would tie parameters that later differ
        for p in dense.parameters():
            p.copy_(torch.randn(p.shape, generator=g))
    agents, steps, points = 3, 4, 5
    example = (
        torch.randn(agents, steps, AGENT_DIM, generator=g),
        torch.tensor([steps - 1, 0, 2]),
        torch.randn(2, points, MAP_DIM, generator=g),
        torch.ones(2, points, dtype=torch.bool),
        torch.randn(1, agents + 2, agents + 2, 3, generator=g),
    )
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's notes on traced shapes and its deprecation
        torch.onnx.export(
            dense,
            example,
            Path(tmp) / "encoder.onnx",
            dynamo=False,
            opset_version=OPSET,
            do_constant_folding=False,  # folds of weights must stay operations on them
            input_names=list(INPUTS),
            output_names=["z"],
            dynamic_axes={
                "history": {0: "agents", 1: "steps"},
                "last": {0: "agents"},
                "polylines": {0: "polylines", 1: "points"},
                "polylines_mask": {0: "polylines", 1: "points"},
                "rel_pose": {1: "tokens", 2: "tokens"},
            },
        )
        return onnx.load(str(Path(tmp) / "encoder.onnx"))


def checked(graph: onnx.ModelProto, encoder: SceneEncoder) -> onnx.ModelProto:
    """The graph, if its inputs are `INPUTS` and every initializer is one of `encoder`'s parameters."""
    names = {PREFIX + k for k, _ in encoder.named_parameters()}
    inputs = tuple(i.name for i in graph.graph.input)
    stray = [i.name for i in graph.graph.initializer if i.name not in names]
    if inputs != INPUTS or stray:
        raise ValueError(f"not an encoder graph of this model: inputs {inputs}, initializers not parameters {stray}")
    return graph


def graph_digest(encoder: SceneEncoder) -> str:
    """What the exported graph depends on: the parameters' names and shapes, the encoder's code,
    the exporter's versions."""
    shapes = {k: list(p.shape) for k, p in encoder.named_parameters()}
    heads = [getattr(layer, "h", 0) for layer in encoder.layers]
    versions = [torch.__version__, onnx.__version__, OPSET]
    text = json.dumps([shapes, heads, versions]) + inspect.getsource(encoder_module)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
