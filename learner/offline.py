"""Offline training of f_theta + f_phi (+ the IL ego head) on a logged dataset, and its validation.

Writes OUT/tb/ (TensorBoard scalars) and OUT/checkpoints/epoch_K.pt + last.pt every epoch; an
interrupted run resumes from last.pt. The command that logs the dataset and runs every offline
stage is `python -m distributed.offline`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from common.config import Config
from learner.checkpoint import Checkpoint, load_checkpoint, load_networks, load_part, save_checkpoint
from learner.dataset import OfflineDataset
from learner.drivable import OFFROAD_M, centreline_distance, lane_waypoints, on_map
from learner.losses import gmm_loss, offroad_losses
from learner.metrics import (
    ade_per_mode,
    min_ade,
    min_ade_total,
    most_likely,
    score_accuracy_total,
    second_difference_total,
)
from learner.models.anchor import constant_velocity_anchor
from learner.models.gmm import GMMOutput
from learner.models.mtr import MTRDecoder, kmeans, last_valid
from learner.models.networks import Networks, current_speed, other_tokens


def offline_parameters(net: Networks) -> list[torch.nn.Parameter]:
    refine = [] if net.refine is None else list(net.refine.parameters())
    return [*net.encoder.parameters(), *net.decoder.parameters(), *refine, *net.ego_head.parameters()]


def scored_futures(batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Every agent's future (B, N_a, T_f, 2) and the steps a prediction is scored on: those of the
    agents present now (the encoder's agent tokens; an absent agent has no prediction)."""
    present = batch["agents_mask"][..., -1].bool()
    return batch["futures"], batch["futures_valid"].bool() & present[..., None]


def offline_losses(net: Networks, batch: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], GMMOutput]:
    """The loss, f_phi's own on every other agent (the GMM loss, or the MTR / GameFormer variants
    of it) plus the GMM loss of the IL ego head; beside it, untrained, minADE and the two off-road
    measures (`offroad_losses`: the modes' distance off the lanes, and its expectation under the
    mode probabilities); with the other agents' predictions."""
    ctx = net.context(batch)
    z, na = ctx.z, batch["agents"].shape[1]
    anchor = net.anchors(batch)
    fut, valid = scored_futures(batch)
    agent_loss, others = net.decoder.loss(z[:, 1:na], anchor[:, 1:], fut[:, 1:], valid[:, 1:], ctx, other_tokens(z, na))
    # every lane refinement stage is supervised as the decoder is, each on the one before it
    stages = net.refine_stages(others, z[:, 1:na], batch, torch.arange(1, na))
    if stages:
        refined = [gmm_loss(stage, fut[:, 1:], valid[:, 1:])[0] for stage in stages]
        agent_loss, others = torch.stack([agent_loss, *refined]).mean(), stages[-1]
    ego_loss, _ = gmm_loss(net.ego_head(z[:, :1], anchor[:, :1]), fut[:, :1], valid[:, :1])
    with torch.no_grad():
        offroad, offroad_score = offroad_losses(others, fut[:, 1:], valid[:, 1:], batch, 1)
        ade = min_ade(others.mean, fut[:, 1:], valid[:, 1:])
    total = agent_loss + ego_loss
    losses = {
        "loss": total,
        "agent_gmm": agent_loss,
        "ego_gmm": ego_loss,
        "offroad": offroad,
        "offroad_score": offroad_score,
        "minADE": ade,
    }
    return losses, others


def train_offline(
    cfg: Config, data_dir: Path, out: Path, progress: bool = True, init_encoder: Path | None = None
) -> Path:
    """Offline training; a fresh run may start its encoder from `init_encoder`'s (`load_part`)."""
    t = cfg.training
    torch.manual_seed(cfg.seed)
    data = OfflineDataset(data_dir)
    train_idx, val_idx = data.split(t.offline_val_fraction, cfg.seed)
    net = Networks(cfg)
    opt = torch.optim.AdamW(offline_parameters(net), lr=t.offline_lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=t.offline_lr_halving_epochs, gamma=0.5)
    ckpt_dir = out / "checkpoints"
    start_epoch, step = 0, 0
    last = ckpt_dir / "last.pt"
    if isinstance(net.decoder, MTRDecoder) and not last.is_file():  # a resumed run has them in its weights
        net.decoder.set_intentions(intention_points(data, train_idx, cfg))
    if init_encoder is not None and not last.is_file():
        load_part(init_encoder, "encoder", net.encoder)
    if last.is_file():
        ck = load_checkpoint(last, expect=cfg)
        net.load_state_dict(ck.model)
        opt.load_state_dict(ck.optimizer or {})
        sched.load_state_dict(ck.state["scheduler"])
        start_epoch, step = ck.state["epoch"] + 1, ck.state["step"]
    writer = SummaryWriter(str(out / "tb"))
    rng = np.random.default_rng(cfg.seed + start_epoch)
    for epoch in range(start_epoch, t.offline_epochs):
        net.train()
        bar = tqdm(
            data.batches(train_idx, t.offline_batch_size, rng),
            total=-(-len(train_idx) // t.offline_batch_size),
            desc=f"epoch {epoch + 1}/{t.offline_epochs}",
            disable=not progress,
        )
        for batch in bar:
            losses, _ = offline_losses(net, batch)
            opt.zero_grad()
            losses["loss"].backward()
            torch.nn.utils.clip_grad_norm_(offline_parameters(net), 5.0)
            opt.step()
            step += 1
            for k, v in losses.items():
                writer.add_scalar(f"train/{k}", float(v.detach()), step)
            bar.set_postfix(loss=f"{losses['loss'].item():.3f}", ade=f"{losses['minADE'].item():.2f}")
        sched.step()
        val = evaluate_offline(net, data, val_idx, t.offline_batch_size, cfg.scenario.dt)
        for name, value in val.items():
            writer.add_scalar(f"val/{name}", value, step)
        writer.add_scalar("lr", opt.param_groups[0]["lr"], step)
        state = {"epoch": epoch, "step": step, "scheduler": sched.state_dict(), "val": val}
        ck = Checkpoint(cfg, net.state_dict(), opt.state_dict(), state, {"stage": "offline"})
        save_checkpoint(ckpt_dir / f"epoch_{epoch + 1:03d}.pt", ck, steps=step)
        save_checkpoint(last, ck, steps=step)
        if progress:
            print(f"epoch {epoch + 1}: " + json.dumps({k: round(v, 4) for k, v in val.items()}), flush=True)
    writer.close()
    return last


@torch.no_grad()
def intention_points(data: OfflineDataset, index: np.ndarray, cfg: Config) -> np.ndarray:
    """MTR's intention points: k-means centres of the other agents' last valid future positions
    (their own frames) over the training split."""
    ends = []
    for batch in data.batches(index, 256, None):
        end, has = last_valid(batch["futures"][:, 1:], batch["futures_valid"][:, 1:])
        ends.append(end[has].numpy())
    return kmeans(np.concatenate(ends).astype(np.float64), cfg.model.modes, seed=cfg.seed)


def constant_velocity_ade(
    batch: dict[str, torch.Tensor], fut: torch.Tensor, valid: torch.Tensor, dt: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """minADE of constant-velocity predictions (each agent's current speed along its own heading)
    for the other agents of a batch, on their futures and scored steps (B, A, T) as `offline_losses`
    scores them, as `min_ade_total`'s (sum, count)."""
    times = dt * torch.arange(1, fut.shape[-2] + 1, dtype=fut.dtype)
    mean = constant_velocity_anchor(current_speed(batch["agents"])[:, 1:], times)[:, :, None]  # one mode
    return min_ade_total(mean, fut, valid)


Pooled = tuple[torch.Tensor, torch.Tensor]
"""A metric as (sum, count) over a batch, so a data set pools it over its own units (agents,
points, triples of steps) rather than averaging per-batch means."""


def trajectory_quality(
    mean: torch.Tensor,
    logits: torch.Tensor,
    fut: torch.Tensor,
    valid: torch.Tensor,
    batch: dict[str, torch.Tensor],
    span: int | None = None,
) -> dict[str, Pooled]:
    """What a motion-prediction reviewer looks at first, for the other agents' most likely mode
    (mean (B, A, M, T, 2) for agent tokens 1..A, their futures and scored steps (B, A, T)): its
    mean absolute second difference against the ground truth's on the same steps, and the fraction
    of its points off the drivable area (`learner.drivable`) among the steps whose ground truth
    lies on the observed map.

    With `span`, also where those off-road points are, which says what could remove them: by
    horizon (`ml_offroad_K`: steps K-span+1..K), the off-road fraction of the mode closest to the
    ground truth (a better score cannot go below it without leaving the truth) and of points where
    every mode is off (no score can avoid those). That searches the nearest waypoint for every
    mode, M times the work, so only `--validate` asks for it."""
    best = most_likely(mean, logits)
    waypoints, wp_valid = lane_waypoints(batch, 1, mean.shape[1])
    judged = on_map(fut, valid, waypoints, wp_valid)
    out: dict[str, Pooled] = {
        "ml_second_diff": second_difference_total(best, valid),
        "gt_second_diff": second_difference_total(fut, valid),
    }
    if span is None:
        off = (centreline_distance(best, waypoints, wp_valid) > OFFROAD_M) & judged
        out["ml_offroad"] = (off.sum(), judged.sum())
        return out
    b, a, m, t, _ = mean.shape
    every = centreline_distance(mean.reshape(b, a, m * t, 2), waypoints, wp_valid).view(b, a, m, t) > OFFROAD_M
    every &= judged[:, :, None]

    def of_mode(index: torch.Tensor) -> torch.Tensor:
        return every.gather(2, index[..., None, None].expand(b, a, 1, t)).squeeze(2)

    likely = of_mode(logits.argmax(-1))  # the mode `most_likely` picks
    out["ml_offroad"] = (likely.sum(), judged.sum())
    for end in range(span, t + 1, span):
        out[f"ml_offroad_{end}"] = (likely[..., end - span : end].sum(), judged[..., end - span : end].sum())
    out["closest_offroad"] = (of_mode(ade_per_mode(mean, fut, valid).argmin(-1)).sum(), judged.sum())
    out["every_mode_offroad"] = (every.all(2).sum(), judged.sum())
    return out


@torch.no_grad()
def evaluate_offline(
    net: Networks, data: OfflineDataset, index: np.ndarray, batch_size: int, dt: float, breakdown: bool = False
) -> dict[str, float]:
    """Validation losses (per-batch means, weighted by samples) and, pooled over the whole split
    so that batching changes nothing: minADE and constant velocity's on the same agents, score
    accuracy, and the most likely mode's smoothness and off-road fraction (`trajectory_quality`),
    the scores with `model.offroad_prior`'s map likelihood as the actors see them; with
    `breakdown`, where its off-road points are (by 2 s of horizon)."""
    net.eval()
    sums: dict[str, list[float]] = {}

    def add(name: str, total: torch.Tensor | float, count: torch.Tensor | float) -> None:
        acc = sums.setdefault(name, [0.0, 0.0])
        acc[0] += float(total)
        acc[1] += float(count)

    for batch in data.batches(index, batch_size, None):
        b = len(batch["agents"])
        losses, others = offline_losses(net, batch)
        for k, v in losses.items():
            if k != "minADE":
                add(k, float(v) * b, b)
        fut, valid = scored_futures(batch)
        fut, valid = fut[:, 1:], valid[:, 1:]  # the other agents
        add("minADE", *min_ade_total(others.mean, fut, valid))
        # what the actors use: the scores with the map prior, if any (training never applies it)
        others = net.with_map_prior(others, batch, torch.arange(1, batch["agents"].shape[1]))
        add("score_accuracy", *score_accuracy_total(others.mean, others.logits, fut, valid))
        add("cv_minADE", *constant_velocity_ade(batch, fut, valid, dt))
        span = round(2.0 / dt) if breakdown else None
        for k, (total, count) in trajectory_quality(others.mean, others.logits, fut, valid, batch, span).items():
            add(k, total, count)
    return {k: total / max(count, 1.0) for k, (total, count) in sums.items()}


def validate(cfg: Config, out: Path) -> dict[str, float]:
    """The validation metrics of OUT/checkpoints/last.pt on the run's own validation split."""
    data = OfflineDataset(out / "dataset")
    _, val_idx = data.split(cfg.training.offline_val_fraction, cfg.seed)
    net = load_networks(out / "checkpoints" / "last.pt", cfg)
    return evaluate_offline(net, data, val_idx, cfg.training.offline_batch_size, cfg.scenario.dt, breakdown=True)
