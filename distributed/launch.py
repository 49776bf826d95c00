"""Online learning: `python -m distributed.launch --config C --local --out runs/NAME [--variant V]`.

`--local` runs actor and learner in this process without importing Ray (tests, debugging, and the
reference for the distributed run). `--resume runs/NAME` continues a run exactly where its last
checkpoint stopped, with the config and variant stored in it. `--init` names the offline model the
networks start from (default: checkpoints/offline_default.pt when present).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from common.config import Config, ConfigError, load_config
from common.variants import VARIANTS, get_variant

DEFAULT_INIT = Path(__file__).resolve().parent.parent / "checkpoints" / "offline_default.pt"


def default_init(cfg: Config) -> Path | None:
    """The shipped offline model, when it was trained for this config's model and observation sizes."""
    from learner.checkpoint import load_checkpoint

    if not DEFAULT_INIT.is_file():
        return None
    shipped = load_checkpoint(DEFAULT_INIT).config
    if shipped.model == cfg.model and shipped.observation == cfg.observation:
        return DEFAULT_INIT
    print(
        f"note: {DEFAULT_INIT.name} was trained for other model/observation sizes; starting from random "
        "weights (pass --init to start from a checkpoint of your own)",
        file=sys.stderr,
    )
    return None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m distributed.launch", description=__doc__)
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--variant", default="mcts-dqn-online-ego", help=f"one of: {', '.join(VARIANTS)}")
    p.add_argument("--local", action="store_true", help="one process, no Ray")
    p.add_argument("--out", type=Path, default=None, help="run directory (checkpoints, tb)")
    p.add_argument("--resume", type=Path, default=None, help="continue the run in this directory")
    p.add_argument("--init", type=Path, default=None, help="offline checkpoint to start from")
    p.add_argument("--episodes", type=int, default=None, help="stop after this many more episodes")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    from learner.checkpoint import CheckpointError, load_checkpoint

    try:
        if not args.local:
            raise ConfigError("only --local (one process, no Ray) is available so far; the Ray launcher comes next")
        if args.resume is not None:
            last = args.resume / "checkpoints" / "last.pt"
            if not last.is_file():
                raise ConfigError(f"{args.resume} is not a run directory (no checkpoints/last.pt)")
            ck = load_checkpoint(last)
            cfg, variant, out = ck.config, get_variant(str(ck.state.get("variant"))), args.resume
        else:
            if args.out is None:
                raise ConfigError("--out is required for a new run")
            if (args.out / "checkpoints" / "last.pt").exists():
                raise ConfigError(f"{args.out} already holds a run; use --resume {args.out} or another --out")
            cfg, variant, out = load_config(args.config, args.set), get_variant(args.variant), args.out
        init = args.init if args.init is not None else default_init(cfg)
        from distributed.local import LocalRunner

        runner = LocalRunner(cfg, variant, out, init=None if args.resume else init, progress=not args.no_progress)
        if args.resume is not None:
            runner.restore(last)
        path = runner.run(max_episodes=args.episodes)
    except (ConfigError, CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    p_ = runner.progress
    print(json.dumps({"checkpoint": str(path), "env_steps": p_.env_steps, "episodes": p_.episodes}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
