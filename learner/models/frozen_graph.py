"""A module's forward, with frozen weights, through ONNX Runtime (`model.inference: onnx`).

An actor's decision is a few hundred small operations at batch one, so eager torch spends much
of its time between them; ONNX Runtime runs the same graph with its operations fused and their
weights pre-packed. A graph does not depend on the weights: it is exported once per model size
and code (`torch.onnx.export`, cached on disk by `GraphSpec.digest`), and a new weight version is
the same graph with its initializers refilled from the live module, a new session in tens of
milliseconds, so actors take each version from the learner with no restart and no re-export.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import numpy_helper
from torch import Tensor, nn

from common.files import write_atomically
from learner.models.encoder import weights_version

log = logging.getLogger(__name__)
OPSET = 18


@dataclass(frozen=True)
class GraphSpec:
    """What a graph is exported from: `module`'s forward traced on `example()` (called where
    tracing may record), with these input and output names; `dynamic_axes` the sizes left free;
    `source` the code the graph depends on beyond the parameters' shapes (part of the cache key)."""

    name: str
    module: nn.Module
    example: Callable[[], tuple[Tensor, ...]]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    dynamic_axes: dict[str, dict[int, str]]
    source: str

    def digest(self) -> str:
        """The cache key: names and shapes of the weights, the example's fixed sizes, the code and
        the exporter's versions."""
        weights = {k: list(t.shape) for k, t in named_weights(self.module).items()}
        with torch.inference_mode(False):
            shapes = [
                [None if i in self.dynamic_axes.get(n, {}) else s for i, s in enumerate(t.shape)]
                for n, t in zip(self.inputs, self.example(), strict=True)
            ]
        versions = [torch.__version__, onnx.__version__, OPSET]
        text = json.dumps([self.name, weights, shapes, self.inputs, self.outputs, versions]) + self.source
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def named_weights(module: nn.Module) -> dict[str, Tensor]:
    """Parameters and buffers by name: what a graph's initializers may be."""
    return {**dict(module.named_buffers()), **dict(module.named_parameters())}


class FrozenGraph:
    """`spec.module`'s forward through ONNX Runtime with the module's current weights: a weight
    change (`load_state_dict`, an optimiser step) is seen on the next call."""

    def __init__(self, spec: GraphSpec, cache_dir: Path | None = None) -> None:
        self.spec = spec
        self.graph = cached_graph(spec, cache_dir)
        self._session: ort.InferenceSession | None = None
        self._key: tuple[tuple[int, int], ...] = ()
        self._params: tuple[Tensor, ...] | None = None

    def __call__(self, *args: Tensor) -> list[Tensor]:
        feed = {k: np.ascontiguousarray(v.numpy()) for k, v in zip(self.spec.inputs, args, strict=True)}
        return [torch.from_numpy(out) for out in self.session().run(None, feed)]

    def __getstate__(self) -> dict[str, object]:
        """Copies (`copy.deepcopy` of a model) build their own session."""
        return {**self.__dict__, "_session": None, "_key": (), "_params": None}

    def session(self) -> ort.InferenceSession:
        """The session of the module's current weights, rebuilt when any parameter changed (keyed
        by `weights_version`, as the encoder's pair-weight folds)."""
        if self._params is None:
            # collected once: walking the module tree cost more than the check itself, and weights
            # change in place (`load_state_dict` copies, optimiser steps, `.to` replaces `.data`)
            self._params = tuple(self.spec.module.parameters())
        key = weights_version(self._params)
        if self._session is None or key != self._key:
            weights = named_weights(self.spec.module)
            for init in self.graph.graph.initializer:
                w = weights[init.name].detach().float().numpy()
                init.CopyFrom(numpy_helper.from_array(np.ascontiguousarray(w), init.name))
            options = ort.SessionOptions()
            options.intra_op_num_threads = options.inter_op_num_threads = 1  # one core per actor
            options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
            self._session = ort.InferenceSession(
                self.graph.SerializeToString(), options, providers=["CPUExecutionProvider"]
            )
            self._key = key
        return self._session


def cached_graph(spec: GraphSpec, cache_dir: Path | None = None) -> onnx.ModelProto:
    """`spec`'s graph (weights: whatever it was exported with; `FrozenGraph` refills them), read
    from `cache_dir` when exported there before."""
    path = None if cache_dir is None else Path(cache_dir) / f"onnx-{spec.name}-{spec.digest()}.onnx"
    if path is not None and path.exists():
        try:
            return checked(onnx.load(str(path)), spec)
        except Exception as e:  # derived data: export again
            log.warning("re-exporting the ONNX %s: %s unreadable (%s)", spec.name, path, e)
    graph = checked(export(spec), spec)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(path, lambda tmp: onnx.save(graph, str(tmp)))
    return graph


def export(spec: GraphSpec) -> onnx.ModelProto:
    """Trace a copy of `spec.module` on its example, every size but the weights' dynamic."""
    with torch.inference_mode(False):  # tracing needs tensors with version counters
        module = copy.deepcopy(spec.module).eval().requires_grad_(False)
        g = torch.Generator().manual_seed(0)
        with torch.no_grad():
            # distinct random weights: the exporter merges initializers with equal values (a fresh
            # model's LayerNorm weights are all ones), which would tie parameters that later differ
            for p in module.parameters():
                p.copy_(torch.randn(p.shape, generator=g))
        with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the exporter's notes on traced shapes and its deprecation
            torch.onnx.export(
                module,
                spec.example(),
                Path(tmp) / "graph.onnx",
                dynamo=False,
                opset_version=OPSET,
                do_constant_folding=False,  # folds of weights must stay operations on them
                input_names=list(spec.inputs),
                output_names=list(spec.outputs),
                dynamic_axes=spec.dynamic_axes,
            )
            return onnx.load(str(Path(tmp) / "graph.onnx"))


def checked(graph: onnx.ModelProto, spec: GraphSpec) -> onnx.ModelProto:
    """The graph, if its inputs and outputs are `spec`'s and every initializer one of its weights."""
    names = named_weights(spec.module)
    inputs = tuple(i.name for i in graph.graph.input)
    outputs = tuple(o.name for o in graph.graph.output)
    stray = [i.name for i in graph.graph.initializer if i.name not in names]
    if inputs != spec.inputs or outputs != spec.outputs or stray:
        raise ValueError(
            f"not a {spec.name} graph of this model: inputs {inputs}, outputs {outputs}, "
            f"initializers not weights {stray}"
        )
    return graph
