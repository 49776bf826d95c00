"""Online learning: `python -m distributed.launch --config C [--local | --address auto] --out runs/NAME`.

Without `--address` it starts a private Ray on this machine; `--address auto` (or host:port) joins
a cluster started with `ray start`; `--num-actors N` sets the rollout actors. `--local` runs actor
and learner in this process without importing Ray (tests, debugging, and the reference for the
distributed run). `--resume runs/NAME` continues a run exactly where its last
checkpoint stopped, with the config and variant stored in it. A new run starts from the checkpoint
`training.init` names (the shipped offline model unless the config says otherwise; `--init F` sets
it) and takes the model keys its config leaves unset from it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from common.config import Config, ConfigError, TrainingConfig
from common.loading import apply_overrides, config_from_dict, configured
from common.variants import VARIANTS, Variant, get_variant, refuse_overridden
from learner.checkpoint import CheckpointError, load_checkpoint, run_config, start_model, start_name

CHECKPOINTS = Path(__file__).resolve().parent.parent / "checkpoints"


def offline_checkpoint(predictor: str | None = None) -> Path:
    """The shipped offline model of an attention predictor (`mtr`, `gameformer`), or ours for None."""
    return CHECKPOINTS / f"offline_{predictor or 'default'}.pt"


def new_run_config(path: Path | None, overrides: list[str]) -> tuple[Config, Path | None]:
    """A new run's config and the checkpoint it starts from: `training.init` (the shipped offline
    model unless the config or `--set` names another, or null), whose model and observation keys
    the run takes where its config leaves them unset (`run_config`)."""
    name = configured(path, overrides, "training", "init", TrainingConfig().init)
    if name is not None and not isinstance(name, str):
        raise ConfigError(f"training.init must be a checkpoint's path or null, got {name!r}")
    init = start_model(name)
    try:
        cfg = run_config(path, overrides, init)
    except ConfigError as exc:
        raise ConfigError(f"{exc}; name another start (--init F) or none (--set training.init=null)") from None
    if init is None:
        return cfg, None
    return dataclasses.replace(cfg, training=dataclasses.replace(cfg.training, init=start_name(init))), init


RESUMABLE = ("training.", "distributed.", "evaluation.")


def resumed_config(stored: Config, overrides: list[str]) -> Config:
    """The run's stored config; on resume only training, distributed and evaluation keys may change
    (e.g. `--set training.online_steps=N` to train longer)."""
    for item in overrides:
        if item.strip().startswith("training.init"):
            raise ConfigError(f"--set {item!r} on --resume: a resumed run keeps the start it was trained from")
        if not item.strip().startswith(RESUMABLE):
            raise ConfigError(f"--set {item!r} on --resume: only {', '.join(k + '*' for k in RESUMABLE)} may change")
    return config_from_dict(apply_overrides(stored.to_dict(), overrides), "--resume config with --set")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m distributed.launch", description=__doc__)
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--variant", default="mcts-dqn-online-ego", help=f"one of: {', '.join(VARIANTS)}")
    p.add_argument("--local", action="store_true", help="one process, no Ray")
    p.add_argument("--address", default=None, help="a running Ray cluster ('auto': the one on this machine)")
    p.add_argument("--num-actors", type=int, default=None, help="rollout actors (default: distributed.num_actors)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the Ray started without --address")
    p.add_argument("--out", type=Path, default=None, help="run directory (checkpoints, tb)")
    p.add_argument("--resume", type=Path, default=None, help="continue the run in this directory")
    p.add_argument("--init", type=Path, default=None, help="the checkpoint a new run starts from (sets training.init)")
    p.add_argument("--episodes", type=int, default=None, help="--local only: stop after this many more episodes")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    try:
        if args.local and args.address is not None:
            raise ConfigError("--local runs without Ray; drop --address (or --local)")
        if args.resume is not None:
            last = args.resume / "checkpoints" / "last.pt"
            if not last.is_file():
                raise ConfigError(f"{args.resume} is not a run directory (no checkpoints/last.pt)")
            if args.init is not None:
                raise ConfigError("--init names a new run's start; a resumed run keeps its own")
            ck = load_checkpoint(last)
            cfg, variant, out = (
                resumed_config(ck.config, args.set),
                get_variant(str(ck.state.get("variant"))),
                args.resume,
            )
            try:
                init = start_model(cfg.training.init)  # what its probes compare a belief with
            except CheckpointError as exc:  # the run itself does not need it
                print(f"note: {exc}; the probes compare with no offline model", file=sys.stderr)
                init = None
        else:
            if args.out is None:
                raise ConfigError("--out is required for a new run")
            if (args.out / "checkpoints" / "last.pt").exists():
                raise ConfigError(f"{args.out} already holds a run; use --resume {args.out} or another --out")
            start = [f"training.init={json.dumps(str(args.init))}"] if args.init is not None else []
            cfg, init = new_run_config(args.config, [*args.set, *start])
            variant, out = get_variant(args.variant), args.out
        refuse_overridden(variant, args.set)
        if init is not None and not args.resume:
            trained = load_checkpoint(init).config.scenario.traffic
            if trained != cfg.scenario.traffic:
                print(
                    f"note: {init} was trained in '{trained}' traffic; this run is in '{cfg.scenario.traffic}'",
                    file=sys.stderr,
                )
        if args.local:
            return _local(cfg, variant, out, init, args, last if args.resume else None)
        return _ray(cfg, variant, out, init, args, last if args.resume else None)
    except (ConfigError, CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _local(
    cfg: Config, variant: Variant, out: Path, init: Path | None, args: argparse.Namespace, resume: Path | None
) -> int:
    from distributed.local import LocalRunner

    runner = LocalRunner(cfg, variant, out, init=None if resume else init, progress=not args.no_progress, offline=init)
    if resume is not None:
        runner.restore(resume)
    path = runner.run(max_episodes=args.episodes)
    p_ = runner.progress
    print(json.dumps({"checkpoint": str(path), "env_steps": runner.env_steps, "episodes": p_.episodes}))
    return 0


def _ray(
    cfg: Config, variant: Variant, out: Path, init: Path | None, args: argparse.Namespace, resume: Path | None
) -> int:
    if args.episodes is not None:
        raise ConfigError("--episodes is for --local runs; a Ray run ends at training.online_steps")
    num_actors = args.num_actors or cfg.distributed.num_actors
    if num_actors < 1:
        raise ConfigError(f"--num-actors must be at least 1, got {num_actors}")
    import ray

    from distributed.cluster import connect
    from distributed.ray_runner import RayRunner, RunStopped

    connect(args.address, args.num_cpus)
    try:
        runner = RayRunner(
            cfg,
            variant,
            out,
            num_actors,
            init=None if resume else init,
            resume=resume,
            progress=not args.no_progress,
            offline=init,
        )
        path = runner.run()
    except RunStopped as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    finally:
        ray.shutdown()
    s = runner.status
    print(
        json.dumps(
            {
                "checkpoint": str(path),
                "env_steps": s.get("env_steps"),
                "episodes": runner.episodes,
                "version": s.get("version"),
                "dropped": s.get("dropped"),
                "rejected": s.get("rejected"),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
