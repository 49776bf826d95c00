"""Strip a checkpoint to what inference needs: `python -m learner.export IN OUT [--half] [--set k=v]`.

Keeps config and weights (optionally stored as float16: half the size, loaded back as float32),
drops optimizer, replay and RNG state. The result loads anywhere a checkpoint does. `--set` may
change only the model keys no network learns (`model.offroad_prior`, `model.inference`): the
exported model then runs under those values wherever a run leaves them unset, as it does every
key it was trained with.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import torch

from common.config import Config, ConfigError
from common.loading import UNTRAINED, apply_overrides, config_from_dict
from learner.checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint


def with_untrained(config: Config, overrides: list[str] | tuple[str, ...], name: str) -> Config:
    """`config` with `key=value` overrides of `UNTRAINED` keys only: any other key would make the
    stored config disagree with the weights it describes."""
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        if key not in UNTRAINED:
            raise ConfigError(f"--set {item!r}: an export may set only {', '.join(UNTRAINED)}, which no network learns")
    return config_from_dict(apply_overrides(config.to_dict(), overrides), f"{name} (with --set overrides)")


def export(src: Path, dst: Path, half: bool, overrides: list[str] | tuple[str, ...] = ()) -> int:
    ck = load_checkpoint(src)
    config = with_untrained(ck.config, overrides, src.name)
    model = {k: (v.half() if half and v.is_floating_point() else v) for k, v in ck.model.items()}
    keep: dict[str, Any] = {
        k: ck.state[k] for k in ("epoch", "step", "val", "variant", "belief_pretrain") if k in ck.state
    }
    meta = {**ck.metadata, "exported_from": src.name, "float16": half}
    save_checkpoint(dst, Checkpoint(config, model, None, keep, meta), steps=int(ck.metadata.get("steps", 0)))
    return dst.stat().st_size


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m learner.export", description=__doc__)
    p.add_argument("src", type=Path)
    p.add_argument("dst", type=Path)
    p.add_argument("--half", action="store_true", help="store floating-point weights as float16")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="an untrained model key")
    args = p.parse_args(argv)
    try:
        size = export(args.src, args.dst, args.half, args.set)
    except (CheckpointError, ConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.dst}: {size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    torch.set_num_threads(1)
    sys.exit(main())
