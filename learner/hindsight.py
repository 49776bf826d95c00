"""The belief in hindsight: f_rho's recurrence re-run over recorded episodes with the current
weights, its predictions beside the futures the episodes showed, and Algorithm 2's belief loss on
them. The online learner and f_rho's offline pre-training both learn through it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from common.experience import EpisodeBuffer
from learner.losses import consistency_loss, gmm_loss
from learner.models.belief import BeliefTable, held_prediction, step_beliefs
from learner.models.gmm import GMMOutput
from learner.models.lane_refine import Lanes
from learner.models.networks import Networks


def episode_beliefs(
    net: Networks, ep: EpisodeBuffer, use_ego: bool, bptt_steps: int = 0
) -> tuple[list[Tensor], list[Tensor]]:
    """The beliefs and frames of a recorded episode under the current f_rho, per step for its
    filled slots (slots are filled from the first): `episodes_beliefs` of one episode, split by step."""
    counts = (ep.ids >= 0).sum(-1).tolist()
    beliefs, frames = episodes_beliefs(net, [ep], use_ego, bptt_steps)
    return list(torch.split(beliefs, counts)), list(torch.split(frames, counts))


def filled_rows(episodes: list[EpisodeBuffer], name: str) -> Tensor:
    """One field of the episodes at every filled (episode, step, slot), in that order: the rows
    `episodes_beliefs` and `consecutive_pairs` number."""
    return torch.cat([torch.from_numpy(getattr(ep, name))[torch.from_numpy(ep.ids >= 0)] for ep in episodes])


def episodes_beliefs(
    net: Networks, episodes: list[EpisodeBuffer], use_ego: bool, bptt_steps: int = 0
) -> tuple[Tensor, Tensor]:
    """The beliefs (latents and frames) of recorded episodes under the current f_rho, one row per
    filled (episode, step, slot) in that order: the actor's recurrence (`step_beliefs`) replayed,
    by agent id, for all episodes side by side (their step t at once). Gradients flow back at most
    `bptt_steps` steps (0: through the whole episode)."""
    filled = [torch.from_numpy(ep.ids >= 0) for ep in episodes]
    z = filled_rows(episodes, "z")
    heading = filled_rows(episodes, "pose")[:, 2]
    x = net.belief.ego_input(z, filled_rows(episodes, "ego_plan") if use_ego else None)  # all steps in one batch
    # each episode's agents get table rows of their own, by id
    rows, step_of, offset = [], [], 0
    for ep, f in zip(episodes, filled, strict=True):
        uniq, inverse = np.unique(ep.ids[f.numpy()], return_inverse=True)
        rows.append(torch.from_numpy(inverse + offset))
        step_of.append(torch.nonzero(f)[:, 0])
        offset += len(uniq)
    row, step = torch.cat(rows), torch.cat(step_of)
    # step-major order: step t of every episode is one contiguous slice
    order = torch.sort(step, stable=True).indices
    # permuted once and split into views: indexing x per step would make its backward fill a
    # zero gradient of every row once per step
    counts = torch.bincount(step).tolist()
    per_step = zip(*(torch.split(v[order], counts) for v in (row, z, x, heading)), strict=True)
    table = BeliefTable.empty(offset, z.shape[-1])
    out: list[Tensor] = []
    out_frame: list[Tensor] = []
    for t, (row_t, z_t, x_t, heading_t) in enumerate(per_step):
        if bptt_steps and t % bptt_steps == 0:
            table = table.detached()
        b, phi, table = step_beliefs(net.belief.cell, table, row_t, z_t, x_t, heading_t)
        out.append(b)
        out_frame.append(phi)
    back = torch.argsort(order)  # to (episode, step, slot) order
    if not out:
        return z[:0], z.new_zeros(0)
    return torch.cat(out)[back], torch.cat(out_frame)[back]


def consecutive_pairs(episodes: list[EpisodeBuffer]) -> Tensor:
    """(P, 2) row indices (current, previous) of one agent at consecutive steps, rows numbering the
    filled (episode, step, slot) entries of the episodes as `episodes_beliefs` returns them."""
    pairs, base = [], 0
    for ep in episodes:
        filled = ep.ids >= 0
        row = np.cumsum(filled.ravel()).reshape(filled.shape) - 1 + base
        same = (ep.ids[1:, :, None] == ep.ids[:-1, None, :]) & filled[1:, :, None]
        t, now, before = np.nonzero(same)
        pairs.append(np.stack([row[t + 1, now], row[t, before]], -1))
        base += int(filled.sum())
    return torch.from_numpy(np.concatenate(pairs)) if pairs else torch.zeros((0, 2), dtype=torch.long)


@dataclass
class Hindsight:
    """Predictions for every filled (episode, step, slot) row of some episodes, with what is known
    of them after the episode."""

    pred: GMMOutput  # (R, M, T_f, ...)
    futures: Tensor  # (R, T_f, 2) in each row's agent frame
    valid: Tensor  # (R, T_f)
    pose: Tensor  # (R, 3) each row's agent frame
    pairs: Tensor  # (P, 2) consecutive rows of one agent (`consecutive_pairs`)

    def supervised(self) -> tuple[GMMOutput, Tensor, Tensor]:
        """The rows whose future is known: (predictions, futures, validity)."""
        k = self.valid.any(-1)
        return GMMOutput(self.pred.mean[k], self.pred.sigma[k], self.pred.logits[k]), self.futures[k], self.valid[k]


def hindsight_predictions(
    net: Networks, episodes: list[EpisodeBuffer], use_ego: bool, bptt_steps: int = 0, recurrent: bool = True
) -> Hindsight:
    """f_phi's predictions from the beliefs of every (step, agent) of the episodes, re-run with the
    current f_rho (from the latents themselves without `recurrent`: the offline model). The
    recurrence is sequential in time, the decoder is not: everything is decoded in one batch."""
    anchor, z = filled_rows(episodes, "anchor"), filled_rows(episodes, "z")
    if recurrent:
        latent, frame = episodes_beliefs(net, episodes, use_ego, bptt_steps)
        pred = held_prediction(net.decoder(latent, anchor), frame)
    else:
        pred = net.decoder(z, anchor)
        latent = z
    futures, valid, pose = (filled_rows(episodes, k) for k in ("futures", "future_valid", "pose"))
    pred = refined_in_hindsight(net, pred, latent, episodes, pose)
    return Hindsight(pred, futures, valid, pose, consecutive_pairs(episodes))


def refined_in_hindsight(
    net: Networks, pred: GMMOutput, latent: Tensor, episodes: list[EpisodeBuffer], pose: Tensor
) -> GMMOutput:
    """`pred` (R, M, T_f, ...) of the filled rows, decoded from `latent` (R, D), refined on the
    lanes their agents were seen with, as the actor refined its modes (`Networks.with_map`; not
    its map prior, which is never trained through: `learner.drivable.map_prior`). The refinement
    is frozen online; the loss's gradient reaches the beliefs through its residual's latent input
    and through the modes it moves (the lookup at the modes' points carries none). Each step's
    lanes are one table, which every agent of that step reads from its own pose."""
    if net.refine is None or not len(latent):
        return pred
    if len({ep.lane_index.shape[1] for ep in episodes}) > 1:
        raise ValueError("episode buffers with different numbers of polyline slots cannot be re-run together")
    tables = [ep.step_lanes() for ep in episodes]
    lanes = torch.cat([torch.from_numpy(lanes) for lanes, _ in tables])
    valid = torch.cat([torch.from_numpy(valid) for _, valid in tables])
    starts = np.cumsum([0, *(len(ep) for ep in episodes[:-1])])
    step = [
        torch.nonzero(torch.from_numpy(ep.ids >= 0))[:, 0] + int(t0) for ep, t0 in zip(episodes, starts, strict=True)
    ]
    p = GMMOutput(pred.mean[:, None], pred.sigma[:, None], pred.logits[:, None])
    out = net.refine(p, latent[:, None], Lanes.of_world(lanes, valid, torch.cat(step), pose))[-1]
    return GMMOutput(out.mean[:, 0], pred.sigma, out.logits[:, 0])


def hindsight_belief_loss(
    net: Networks, episodes: list[EpisodeBuffer], use_ego: bool, bptt_steps: int, consistency_weight: float
) -> tuple[Tensor, dict[str, float]]:
    """Algorithm 2's hindsight loss, the GMM loss of the re-run beliefs' predictions averaged over
    every supervised (step, agent) of the episodes, plus `consistency_weight` times their
    consistency (`learner.losses.consistency_loss`); returns (loss, its parts)."""
    h = hindsight_predictions(net, episodes, use_ego, bptt_steps)
    pred, target, valid = h.supervised()
    zero = torch.zeros(())  # no gradient: nothing to learn from
    gmm = gmm_loss(pred, target, valid)[0] if len(target) else zero
    cons = consistency_loss(h.pred.mean, h.pose, h.pairs) if len(h.pairs) else zero
    loss = gmm + consistency_weight * cons if consistency_weight else gmm
    return loss, {"gmm_loss": float(gmm.detach()), "consistency_loss": float(cons.detach())}
