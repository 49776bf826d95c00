"""All networks of the method in one module, so one state_dict holds them and one checkpoint restores them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from common.config import Config
from common.layout import AGENT_FEATURES
from learner.drivable import map_prior, waypoints_of
from learner.geometry import to_local, wrap_angle
from learner.models.anchor import agent_anchors, anchor_times
from learner.models.belief import BeliefUpdate
from learner.models.context import SceneContext
from learner.models.decoder import GMMDecoder
from learner.models.encoder import SceneEncoder
from learner.models.gameformer import GameFormerDecoder
from learner.models.gmm import GMMOutput
from learner.models.lane_refine import LaneRefinement, Lanes
from learner.models.mtr import MTRDecoder
from learner.models.qnet import TwinQ

if TYPE_CHECKING:
    from learner.models.frozen_graph import FrozenGraph, GraphSpec
    from learner.models.onnx_encoder import OnnxEncoder

OBS_KEYS = ("agents", "agents_mask", "polylines", "polylines_mask", "rel_pose")
AGENT_VX = AGENT_FEATURES.index("vx")


class Networks(nn.Module):
    """f_theta (encoder), f_phi (decoder), the IL ego head, f_rho (belief) and the twin Q nets."""

    anchor_times: Tensor

    def __init__(self, cfg: Config) -> None:
        super().__init__()
        m, o = cfg.model, cfg.observation
        self.encoder = SceneEncoder(m)
        self.decoder: GMMDecoder | MTRDecoder | GameFormerDecoder
        if m.predictor == "mtr":
            self.decoder = MTRDecoder(cfg)
        elif m.predictor == "gameformer":
            self.decoder = GameFormerDecoder(cfg)
        else:
            self.decoder = GMMDecoder(m.hidden_dim, m.modes, o.future_steps, cfg.scenario.dt)
        self.refine = (
            LaneRefinement(m.hidden_dim, o.future_steps, cfg.scenario.dt, m.lane_refinement)
            if m.lane_refinement
            else None
        )
        self.ego_head = GMMDecoder(m.hidden_dim, m.modes, o.future_steps, cfg.scenario.dt)
        self.belief = BeliefUpdate(m.hidden_dim, m.ego_plan_steps, m.frame_gate)
        self.q = TwinQ(m.hidden_dim, m.num_actions)
        self.offroad_prior = m.offroad_prior
        self.inference, self.cache_dir = m.inference, Path(cfg.scenario.cache_dir)
        self._onnx: OnnxEncoder | None = None
        self._graphs: dict[str, FrozenGraph] = {}  # the other networks' graphs, by name
        self.register_buffer("anchor_times", anchor_times(o.future_steps, cfg.scenario.dt), persistent=False)

    def load_weights(self, weights: dict[str, Tensor]) -> int:
        """`load_state_dict` that copies only the tensors whose values changed, so what is built
        from the unchanged ones (the frozen encoder's ONNX session and pair-weight folds, online)
        stays built; returns how many changed. Missing, unexpected or mis-shaped entries fail as
        `load_state_dict` fails."""
        own = self.state_dict()
        if set(weights) != set(own) or any(weights[k].shape != t.shape for k, t in own.items()):
            self.load_state_dict(weights)  # raises, naming every bad entry
            return len(own)
        changed = [k for k, t in own.items() if not torch.equal(weights[k].to(t.dtype), t)]
        with torch.no_grad():
            for k in changed:
                own[k].copy_(weights[k])  # shares the parameter's version counter, as its rebuilds need
        return len(changed)

    def on_onnx(self) -> bool:
        """Whether calls without gradients run through ONNX Runtime (`model.inference`)."""
        return self.inference == "onnx" and not torch.is_grad_enabled()

    def encode(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """(z, token_mask) of a batch; one observation without gradients runs on `model.inference`."""
        inputs = [batch[k] for k in OBS_KEYS]
        if inputs[0].shape[0] == 1 and self.on_onnx():
            if self._onnx is None:
                # imported here: processes that only train never load ONNX Runtime
                from learner.models.onnx_encoder import OnnxEncoder

                self._onnx = OnnxEncoder(self.encoder, self.cache_dir)
            return self._onnx(*inputs)
        return self.encoder(*inputs)  # type: ignore[no-any-return]

    def frozen(self, name: str, spec: Callable[[], GraphSpec]) -> FrozenGraph:
        """The graph `name`, built from `spec()` on first use."""
        if name not in self._graphs:
            from learner.models.frozen_graph import FrozenGraph  # as in `encode`

            self._graphs[name] = FrozenGraph(spec(), self.cache_dir)
        return self._graphs[name]

    def belief_input(self, z: Tensor, plan: Tensor | None) -> Tensor:
        """f_rho's input x_t (`BeliefUpdate.ego_input`) of agents (n, D) with plans (n, T_o, 3);
        without gradients on `model.inference`."""
        if plan is None or not len(z) or not self.on_onnx():
            return self.belief.ego_input(z, plan)
        from learner.models.onnx_heads import belief_input_spec

        return self.frozen("belief_input", lambda: belief_input_spec(self.belief, z, plan))(z, plan)[0]

    def belief_cell(self, x: Tensor, prev: Tensor) -> tuple[Tensor, Tensor | None]:
        """`BeliefUpdate.cell` of agents (n, D); without gradients on `model.inference`: the cell
        the actor steps `step_beliefs` with."""
        if not len(x) or not self.on_onnx():
            return self.belief.cell(x, prev)
        from learner.models.onnx_heads import belief_cell_spec

        out = self.frozen("belief_cell", lambda: belief_cell_spec(self.belief, x, prev))(x, prev)
        return out[0], out[1] if len(out) > 1 else None

    def decode(self, latent: Tensor, anchor: Tensor, ctx: SceneContext, tokens: Tensor) -> GMMOutput:
        """f_phi on latents (B, A, D) with anchors (B, A, R, K, 2) of tokens (B, A); one
        observation's GMM decoding without gradients runs on `model.inference`."""
        if isinstance(self.decoder, GMMDecoder) and latent.shape[0] == 1:
            return self.decode_gmm("decoder", self.decoder, latent, anchor)
        return self.decoder(latent, anchor, ctx, tokens)

    def decode_ego(self, z: Tensor, anchor: Tensor) -> GMMOutput:
        """The IL head on the ego latent (D,) with its anchors (R, K, 2)."""
        return self.decode_gmm("ego_head", self.ego_head, z, anchor)

    def decode_gmm(self, name: str, decoder: GMMDecoder, latent: Tensor, anchor: Tensor) -> GMMOutput:
        """`decoder` on latents (..., D), anchors (..., R, K, 2); without gradients through graph `name`."""
        lead = latent.shape[:-1]
        if not lead.numel() or not self.on_onnx():
            return decoder(latent, anchor)
        from learner.models.onnx_heads import gmm_spec

        flat, anchors = latent.reshape(-1, latent.shape[-1]), anchor.reshape(-1, *anchor.shape[-3:])
        out = self.frozen(name, lambda: gmm_spec(decoder, flat, anchors))(flat, anchors)
        return GMMOutput(*(o.view(*lead, *o.shape[1:]) for o in out))

    def context(self, batch: dict[str, Tensor]) -> SceneContext:
        """The batch encoded, with what the attention decoders also read: masks and relative poses."""
        z, mask = self.encode(batch)
        return SceneContext(z, mask, batch["rel_pose"], batch)

    def anchors(self, batch: dict[str, Tensor]) -> Tensor:
        """(B, N_a, R, K, 2) every agent token's anchors (`learner.models.anchor`), in its own frame."""
        return agent_anchors(current_speed(batch["agents"]), self.anchor_times)

    def refine_stages(
        self, pred: GMMOutput, latent: Tensor, batch: dict[str, Tensor], tokens: Tensor
    ) -> list[GMMOutput]:
        """Every `model.lane_refinement` stage's output for `pred` (B, A, ...) of agent tokens
        `tokens` (A,) with latents (B, A, D), modes in each agent's current frame; none when off."""
        if self.refine is None or tokens.numel() == 0:
            return []
        return self.refine(pred, latent, Lanes.of(batch, tokens))  # type: ignore[no-any-return]

    def with_map(self, pred: GMMOutput, latent: Tensor, batch: dict[str, Tensor], tokens: Tensor) -> GMMOutput:
        """The predictions every user of f_phi reads: `pred` refined on the lanes, then with the
        map prior on its scores (`refine_stages`, `with_map_prior`)."""
        stages = self.refine_stages(pred, latent, batch, tokens)
        return self.with_map_prior(stages[-1] if stages else pred, batch, tokens)

    def with_map_prior(self, pred: GMMOutput, batch: dict[str, Tensor], tokens: Tensor) -> GMMOutput:
        """`pred` (B, A, ...) of agent tokens `tokens` (A,) with `model.offroad_prior`'s map
        likelihood on its scores (`learner.drivable.map_prior`); unchanged at 0."""
        if not self.offroad_prior or tokens.numel() == 0:
            return pred
        waypoints, valid = waypoints_of(batch, tokens)  # only the agents predicted for
        logits = map_prior(pred.logits, pred.mean, waypoints.flatten(2, 3), valid.flatten(2, 3), self.offroad_prior)
        return GMMOutput(pred.mean, pred.sigma, logits)

    def predict_offline(self, batch: dict[str, Tensor]) -> tuple[GMMOutput, GMMOutput, Tensor]:
        """The offline model: decode every agent token (others via f_phi, the ego via the IL head)."""
        ctx = self.context(batch)
        z, na = ctx.z, batch["agents"].shape[1]
        anchor = self.anchors(batch)
        others = self.decoder(z[:, 1:na], anchor[:, 1:], ctx, other_tokens(z, na))
        others = self.with_map(others, z[:, 1:na], batch, torch.arange(1, na))
        return others, self.ego_head(z[:, :1], anchor[:, :1]), ctx.mask[:, :na]


def other_tokens(z: Tensor, num_agents: int) -> Tensor:
    """(B, N_a - 1) token indices of the non-ego agents."""
    return torch.arange(1, num_agents, device=z.device).expand(z.shape[0], -1)


def current_speed(agents: Tensor) -> Tensor:
    """Speed along its own heading at the current step (feature vx of the last history step)."""
    return agents[..., -1, AGENT_VX]


@dataclass
class InferenceSettings:
    """Actors run frozen weights on one intra-op thread with no autograd state."""

    threads: int = 1

    def apply(self) -> None:
        torch.set_num_threads(self.threads)


def relative_poses_torch(poses: Tensor) -> Tensor:
    """(B, T, 3) token poses in any common frame -> (B, T, T, 3) pose of j in the frame of i."""
    xy = to_local(poses[:, None, :, :2], poses[:, :, None, :])
    dh = wrap_angle(poses[:, None, :, 2] - poses[:, :, None, 2])
    return torch.cat([xy, dh[..., None]], dim=-1)


def obs_to_batch(observations: list[dict[str, NDArray[np.generic]]]) -> dict[str, Tensor]:
    """Stack env observations into model inputs (masks as bool)."""
    out: dict[str, Tensor] = {}
    for k in OBS_KEYS:
        arr = np.stack([o[k] for o in observations])
        out[k] = torch.from_numpy(arr.astype(bool) if k.endswith("mask") else arr.astype(np.float32))
    return out
