"""What an actor runs per decision after the encoder, through ONNX Runtime (`model.inference:
onnx`): f_rho's ego-gated input and its recurrent cell, and the GMM decoders (f_phi, the IL
head). Each is one graph (`learner.models.frozen_graph`) traced at the sizes of its first call,
the number of agents left free; in eager torch the three take about as long as the whole encoder
on ONNX Runtime, for a twentieth of its arithmetic."""

from __future__ import annotations

import inspect

import torch
from torch import Tensor, nn

from learner.models import belief as belief_module
from learner.models import decoder as decoder_module
from learner.models.belief import BeliefUpdate
from learner.models.decoder import GMMDecoder
from learner.models.frozen_graph import GraphSpec

AGENTS = {0: "agents"}


class BeliefInput(nn.Module):
    """x_t = `BeliefUpdate.ego_input(z, plan)` as a graph's forward."""

    def __init__(self, f_rho: BeliefUpdate) -> None:
        super().__init__()
        self.f_rho = f_rho

    def forward(self, z: Tensor, plan: Tensor) -> Tensor:
        return self.f_rho.ego_input(z, plan)


class BeliefCell(nn.Module):
    """`BeliefUpdate.cell(x, prev)` as a graph's forward (the frame gate's output only with one)."""

    def __init__(self, f_rho: BeliefUpdate) -> None:
        super().__init__()
        self.f_rho = f_rho

    def forward(self, x: Tensor, prev: Tensor) -> tuple[Tensor, ...]:
        b, hold = self.f_rho.cell(x, prev)
        return (b,) if hold is None else (b, hold)


class GMMHead(nn.Module):
    """`GMMDecoder(latent, anchor)` as a graph's forward: (mean, sigma, logits)."""

    def __init__(self, decoder: GMMDecoder) -> None:
        super().__init__()
        self.decoder = decoder

    def forward(self, latent: Tensor, anchor: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        out = self.decoder(latent, anchor)
        return out.mean, out.sigma, out.logits


def like(args: tuple[Tensor, ...]) -> tuple[tuple[int, ...], ...]:
    return tuple(tuple(a.shape) for a in args)


def random_example(shapes: tuple[tuple[int, ...], ...]) -> tuple[Tensor, ...]:
    g = torch.Generator().manual_seed(0)
    return tuple(torch.randn(s, generator=g) for s in shapes)


def belief_input_spec(f_rho: BeliefUpdate, z: Tensor, plan: Tensor) -> GraphSpec:
    shapes = like((z, plan))
    return GraphSpec(
        "belief-input",
        BeliefInput(f_rho),
        lambda: random_example(shapes),
        ("z", "plan"),
        ("x",),
        {"z": AGENTS, "plan": AGENTS, "x": AGENTS},
        inspect.getsource(belief_module),
    )


def belief_cell_spec(f_rho: BeliefUpdate, x: Tensor, prev: Tensor) -> GraphSpec:
    shapes = like((x, prev))
    outputs = ("b",) if f_rho.frame is None else ("b", "hold")
    return GraphSpec(
        "belief-cell",
        BeliefCell(f_rho),
        lambda: random_example(shapes),
        ("x", "prev"),
        outputs,
        {k: AGENTS for k in ("x", "prev", *outputs)},
        inspect.getsource(belief_module),
    )


def gmm_spec(decoder: GMMDecoder, latent: Tensor, anchor: Tensor) -> GraphSpec:
    shapes = like((latent, anchor))
    return GraphSpec(
        "gmm-decoder",
        GMMHead(decoder),
        lambda: random_example(shapes),
        ("latent", "anchor"),
        ("mean", "sigma", "logits"),
        {k: AGENTS for k in ("latent", "anchor", "mean", "sigma", "logits")},
        inspect.getsource(decoder_module),
    )
