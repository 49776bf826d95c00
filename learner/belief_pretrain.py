"""Offline pre-training of f_rho: truncated back-propagation through driven episodes.

The paper's model "learns from both offline data and online interactions". Online, f_rho learns
from one episode at a time; starting it from a recurrence that already holds a belief across
frames means online learning refines a memory instead of inventing one. The episodes are drives
of the `offline` suite (by MCTS on the offline model, or the expert: `training.belief_pretrain_driver`)
seen through the frozen offline encoder (`actors.dataset`), the
loss is the online learner's own hindsight loss, and only f_rho moves: the offline model's
encoder and decoder stay as offline training left them, so the offline baseline is unchanged.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from common.config import Config
from common.experience import EpisodeBuffer
from learner.hindsight import (
    consecutive_pairs,
    episodes_beliefs,
    filled_rows,
    hindsight_belief_loss,
    hindsight_predictions,
)
from learner.losses import consistency_loss, gmm_loss
from learner.metrics import min_ade, score_accuracy
from learner.models.networks import Networks


@torch.no_grad()
def belief_validation(net: Networks, episodes: list[EpisodeBuffer]) -> dict[str, float]:
    """GMM loss, minADE, score accuracy and consistency of the beliefs' predictions, and of the
    offline model's (the latents decoded directly), on the same steps; and the gates' mean
    openings."""
    out = gate_means(net, episodes)
    for name, recurrent in (("belief", True), ("offline", False)):
        h = hindsight_predictions(net, episodes, use_ego=True, recurrent=recurrent)
        pred, target, valid = h.supervised()
        out[f"{name}_gmm"] = float(gmm_loss(pred, target, valid)[0])
        out[f"{name}_minADE"] = float(min_ade(pred.mean, target, valid))
        out[f"{name}_score_accuracy"] = float(score_accuracy(pred.mean, pred.logits, target, valid))
        out[f"{name}_consistency"] = float(consistency_loss(h.pred.mean, h.pose, h.pairs))
    return out


@torch.no_grad()
def gate_means(net: Networks, episodes: list[EpisodeBuffer]) -> dict[str, float]:
    """Means of f_rho's keep gate k and frame gate h (nan without one) over every tracked agent's
    steps after its first (seen at the step before): how much of the previous belief and of the
    previous frame the recurrence holds (0: none, the offline model; 1: all)."""
    pairs = consecutive_pairs(episodes)
    if not len(pairs):
        return {"keep": float("nan"), "frame": float("nan")}
    now, before = pairs[:, 0], pairs[:, 1]
    prev = episodes_beliefs(net, episodes, use_ego=True)[0][before]
    x = net.belief.ego_input(filled_rows(episodes, "z")[now], filled_rows(episodes, "ego_plan")[now])
    hold = net.belief.frame_hold(x, prev)
    return {
        "keep": float(net.belief.keep_gate(x, prev).mean()),
        "frame": float("nan") if hold is None else float(hold.mean()),
    }


def pretrain_belief(
    cfg: Config, net: Networks, episodes: list[EpisodeBuffer], progress: bool = True
) -> list[dict[str, float]]:
    """Train f_rho (with the ego's plan as input, as the full method runs it) on the episodes for
    `training.belief_pretrain_epochs`; a tenth of them held out. Returns the validation metrics
    before training and after each epoch."""
    t = cfg.training
    if len(episodes) < 2:
        raise ValueError(
            f"f_rho's pre-training holds a tenth of its episodes out: it needs at least 2, got {len(episodes)}"
        )
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    order = rng.permutation(len(episodes))
    n_val = min(max(1, round(len(episodes) * t.offline_val_fraction)), len(episodes) - 1)
    val = [episodes[i] for i in order[:n_val]]
    train = [episodes[i] for i in order[n_val:]]
    net.requires_grad_(False)
    net.belief.requires_grad_(True)
    opt = torch.optim.Adam(net.belief.parameters(), lr=t.belief_pretrain_lr)
    history = [belief_validation(net, val)]
    size = t.belief_batch_episodes
    for epoch in range(t.belief_pretrain_epochs):
        batches = [
            [train[i] for i in idx] for idx in np.array_split(rng.permutation(len(train)), -(-len(train) // size))
        ]
        for batch in tqdm(batches, desc=f"f_rho epoch {epoch + 1}", disable=not progress):
            loss, _ = hindsight_belief_loss(net, batch, True, t.belief_bptt_steps, t.belief_pretrain_consistency_weight)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.belief.parameters(), 5.0)
            opt.step()
        history.append(belief_validation(net, val))
        if progress:
            print(f"f_rho epoch {epoch + 1}: " + ", ".join(f"{k} {v:.4f}" for k, v in history[-1].items()), flush=True)
    net.requires_grad_(True)
    return history
