"""Strip a checkpoint to what inference needs: `python -m learner.export IN OUT [--half]`.

Keeps config and weights (optionally stored as float16: half the size, loaded back as float32),
drops optimizer, replay and RNG state. The result loads anywhere a checkpoint does.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import torch

from learner.checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint


def export(src: Path, dst: Path, half: bool) -> int:
    ck = load_checkpoint(src)
    model = {k: (v.half() if half and v.is_floating_point() else v) for k, v in ck.model.items()}
    keep: dict[str, Any] = {
        k: ck.state[k] for k in ("epoch", "step", "val", "variant", "belief_pretrain") if k in ck.state
    }
    meta = {**ck.metadata, "exported_from": src.name, "float16": half}
    save_checkpoint(dst, Checkpoint(ck.config, model, None, keep, meta), steps=int(ck.metadata.get("steps", 0)))
    return dst.stat().st_size


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m learner.export", description=__doc__)
    p.add_argument("src", type=Path)
    p.add_argument("dst", type=Path)
    p.add_argument("--half", action="store_true", help="store floating-point weights as float16")
    args = p.parse_args(argv)
    try:
        size = export(args.src, args.dst, args.half)
    except CheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.dst}: {size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    torch.set_num_threads(1)
    sys.exit(main())
