"""Choose the temperature tau of a trained model's DQN prior on held-out `online` scenarios.

    python -m distributed.tune_prior --checkpoint RUN/checkpoints/last.pt --out TUNED.pt [--num-actors K]

The root prior is softmax(Q / tau) (paper Eq. 9 has tau = 1). Q is on the reward's scale, so tau
is what makes the prior guide the search rather than overrule it. Each candidate tau plays the
checkpoint's variant on the same held-out `online` scenarios (the candidates after the
`training.online_scenarios` that training draws from, as the probes do: never `test`); the tau with
the highest success, then reward, is written into a copy of the checkpoint as
`model.prior_temperature`, with every candidate's figures in its state (`prior_tuning`), so every
later evaluation of that checkpoint plans with it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from common.config import Config, ConfigError
from common.variants import get_variant, refuse_overridden
from distributed.cluster import connected
from distributed.evaluate import evaluate
from learner.checkpoint import CheckpointError, load_checkpoint, run_config, save_checkpoint

TEMPERATURES = (1.0, 3.0, 10.0, 30.0, 100.0)


def sweep(
    cfg: Config, variant: str, checkpoint: Path, temperatures: tuple[float, ...], episodes: int, num_actors: int
) -> dict[float, dict[str, Any]]:
    """Success, reward and root prior entropy of the variant at each tau on the held-out scenarios."""
    out: dict[float, dict[str, Any]] = {}
    for tau in temperatures:
        at = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, prior_temperature=tau))
        report = evaluate(
            at, variant, "online", episodes, False, checkpoint=checkpoint, num_actors=num_actors,
            start=cfg.training.online_scenarios,
        )  # fmt: skip
        out[tau] = {k: report[k] for k in ("success_rate", "episode_reward", "prior_entropy")}
        print(json.dumps({"prior_temperature": tau, **out[tau]}), flush=True)
    return out


def best(found: dict[float, dict[str, Any]]) -> float:
    """The tau of the highest success, then the highest reward, then the smallest tau."""
    return max(found, key=lambda t: (found[t]["success_rate"], found[t]["episode_reward"], -t))


def check_candidates(temperatures: list[float], episodes: int, episodes_flag: str = "--episodes") -> None:
    """Refuse candidates no sweep can play, before anything starts."""
    if any(t <= 0 for t in temperatures) or episodes < 1:
        raise ConfigError(f"--temperatures must be positive and {episodes_flag} at least 1")


def tune(
    cfg: Config, variant: str, checkpoint: Path, temperatures: tuple[float, ...], episodes: int, num_actors: int
) -> dict[str, Any]:
    """The sweep on the held-out scenarios and the tau it chooses, as a checkpoint records it."""
    found = sweep(cfg, variant, checkpoint, temperatures, episodes, num_actors)
    start = cfg.training.online_scenarios
    return {"suite": "online", "start": start, "episodes": episodes, "found": found, "prior_temperature": best(found)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m distributed.tune_prior", description=__doc__)
    p.add_argument(
        "--checkpoint", type=Path, required=True, help="a trained checkpoint of a variant with the DQN prior"
    )
    p.add_argument("--out", type=Path, required=True, help="where the tuned copy of the checkpoint is written")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="YAML config the sweep plays under, the held-out scenarios after its training.online_scenarios "
        "(default: the built-in defaults; model keys are the checkpoint's either way)",
    )
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.add_argument("--temperatures", type=float, nargs="+", default=list(TEMPERATURES), help="candidate taus")
    p.add_argument("--episodes", type=int, default=30, help="held-out online scenarios per candidate")
    p.add_argument("--num-actors", type=int, default=0, help="fan episodes out over this many Ray actors")
    p.add_argument("--address", default=None, help="with --num-actors: a running Ray cluster (default: start one)")
    args = p.parse_args(argv)
    try:
        ck = load_checkpoint(args.checkpoint)
        variant = str(ck.state.get("variant", "mcts-dqn-online-ego"))
        if get_variant(variant).prior != "q":
            raise ConfigError(f"{args.checkpoint} is a {variant} run, whose search has no DQN prior to tune")
        refuse_overridden(get_variant(variant), args.set)
        check_candidates(args.temperatures, args.episodes)
        cfg = run_config(args.config, args.set, args.checkpoint)
        with connected(args.num_actors, args.address):
            tuning = tune(cfg, variant, args.checkpoint, tuple(args.temperatures), args.episodes, args.num_actors)
    except (ConfigError, CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    tau = tuning.pop("prior_temperature")
    tuned = dataclasses.replace(ck.config, model=dataclasses.replace(ck.config.model, prior_temperature=tau))
    save_checkpoint(args.out, dataclasses.replace(ck, config=tuned, state={**ck.state, "prior_tuning": tuning}))
    print(json.dumps({"prior_temperature": tau, "out": str(args.out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
