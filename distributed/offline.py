"""Every offline stage in one command: log the dataset, train f_theta + f_phi (+ the IL ego head)
on it, then pre-train f_rho on driven episodes.

    python -m distributed.offline --config configs/default.yaml --out runs/offline

Writes OUT/dataset/ (shards + manifest; reused on re-runs), OUT/tb/ (TensorBoard scalars),
OUT/checkpoints/epoch_K.pt + last.pt every epoch (an interrupted run resumes from last.pt) and,
unless `training.belief_pretrain_episodes` is 0, OUT/checkpoints/pretrained.pt: the offline model
with a recurrence that already holds (the checkpoint to export and start online learning from).
The simulator drives the episodes (`actors.dataset`), the learner trains on them (`learner.offline`,
`learner.belief_pretrain`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from actors.dataset import log_belief_episodes, log_offline_dataset
from common.config import Config, ConfigError
from common.loading import load_config
from learner.belief_pretrain import pretrain_belief
from learner.checkpoint import Checkpoint, CheckpointError, load_checkpoint, load_part, save_checkpoint
from learner.dataset import DatasetError
from learner.models.networks import Networks
from learner.offline import train_offline, validate


def pretrain_stage(cfg: Config, out: Path, progress: bool = True, offline_model: Path | None = None) -> Path:
    """f_rho's offline pre-training (`learner.belief_pretrain`) on top of OUT/checkpoints/last.pt,
    or on every network but f_rho of `offline_model` (f_rho then starts untrained): writes
    OUT/checkpoints/pretrained.pt, the offline model with a recurrence that already holds."""
    net = Networks(cfg)
    if offline_model is None:
        ck = load_checkpoint(out / "checkpoints" / "last.pt", expect=cfg)
        net.load_state_dict(ck.model)
        state, steps = ck.state, int(ck.state.get("step", 0))
    else:
        for name, part in net.named_children():
            if name != "belief":
                load_part(offline_model, name, part)
        given = load_checkpoint(offline_model).state  # its offline training's epoch, step and validation
        state = {k: given[k] for k in ("epoch", "step", "val") if k in given}
        steps = int(state.get("step", 0))
    episodes = log_belief_episodes(cfg, net, progress)
    history = pretrain_belief(cfg, net, episodes, progress)
    path = out / "checkpoints" / "pretrained.pt"
    meta = {"stage": "offline+belief"}
    save_checkpoint(path, Checkpoint(cfg, net.state_dict(), None, {**state, "belief_pretrain": history}, meta), steps)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m distributed.offline", description=__doc__)
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--no-train", action="store_true", help="only log the dataset")
    p.add_argument(
        "--init-encoder",
        type=Path,
        default=None,
        help="start f_theta from this checkpoint's encoder (any format version with the same encoder shapes)",
    )
    p.add_argument(
        "--validate",
        action="store_true",
        help="print the last checkpoint's validation metrics (with constant velocity's minADE, and where the "
        "most likely mode's off-road points are)",
    )
    p.add_argument(
        "--belief-only",
        action="store_true",
        help="only re-run f_rho's offline pre-training on OUT/checkpoints/last.pt (writes pretrained.pt)",
    )
    p.add_argument(
        "--offline-model",
        type=Path,
        default=None,
        help="with --belief-only: pre-train a new f_rho on this checkpoint's other networks instead of last.pt's "
        "(e.g. the shipped checkpoints/offline_default.pt)",
    )
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    try:
        cfg = load_config(args.config, args.set)
        if args.offline_model is not None and not args.belief_only:
            raise ValueError("--offline-model is an option of --belief-only")
        if args.validate:
            print(json.dumps(validate(cfg, args.out)))
            return 0
        if args.belief_only:
            path = pretrain_stage(cfg, args.out, not args.no_progress, args.offline_model)
            print(f"checkpoint with f_rho pre-trained: {path}")
            return 0
        log_offline_dataset(cfg, args.out / "dataset", progress=not args.no_progress)
        if not args.no_train:
            path = train_offline(cfg, args.out / "dataset", args.out, not args.no_progress, args.init_encoder)
            print(f"checkpoint: {path}")
            if cfg.training.belief_pretrain_episodes > 0 and cfg.model.predictor == "gmm":
                path = pretrain_stage(cfg, args.out, progress=not args.no_progress)
                print(f"checkpoint with f_rho pre-trained: {path}")
    except (ConfigError, DatasetError, CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
