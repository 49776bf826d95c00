"""Evaluate a policy on a suite of scenarios.

    python -m distributed.evaluate --policy idm --suite test --episodes N --out DIR [--num-actors K]


Writes DIR/report.json (keys in DESIGN.md, plus `traffic`, and with a checkpoint `checkpoint_traffic`
and a `warning` if the two differ; prediction metrics null for policies that predict
nothing) and DIR/report.md (summary plus one row per episode).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Literal

from tqdm import tqdm

from actors.env import DrivingEnv
from actors.episode import EpisodeResult, run_episode
from actors.expert import ExpertCache, admitted_scenarios
from actors.learned_agent import LearnedAgent
from actors.policies import POLICIES, Policy, make_policy
from actors.predictors import ConstantVelocityPredictor, LogPredictor, ModelPredictor, Predictor, RoutePredictor
from actors.scenario_log import LogCache
from actors.scenarios import Scenario, load_suite
from common.config import ATTENTION_PREDICTORS, Config, ConfigError
from common.variants import VARIANTS, get_variant, refuse_overridden
from distributed.cluster import connected
from distributed.report import summary, write_report
from learner.checkpoint import CheckpointError, load_checkpoint, load_networks, run_config
from learner.metrics import PREDICTION_KEYS
from learner.models.networks import InferenceSettings, Networks

PREDICTORS = ("log", "route", "cv", "checkpoint", *ATTENTION_PREDICTORS)


def load_offline_model(cfg: Config, checkpoint: Path | bytes) -> Networks:
    """The offline model (f_theta + f_phi) a belief variant is compared with, under `cfg`: its
    f_rho is never run, so it may be built with or without the frame gate, as it was saved."""
    gate = load_checkpoint(checkpoint).config.model.frame_gate
    return load_networks(checkpoint, dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, frame_gate=gate)))


def make_predictor(name: str | None, cfg: Config, checkpoint: Path | bytes | None) -> Predictor | None:
    if name is None:
        return None
    if name == "log":
        return LogPredictor(
            LogCache(cfg.scenario, cfg.observation.future_steps), cfg.observation.future_steps, cfg.scenario.dt
        )
    if name == "route":
        return RoutePredictor(cfg.observation.future_steps, cfg.scenario.dt)
    if name == "cv":
        return ConstantVelocityPredictor(cfg.observation.future_steps, cfg.scenario.dt)
    if name == "checkpoint":
        if checkpoint is None:
            raise ConfigError("--predictor checkpoint needs --checkpoint PATH")
        return ModelPredictor(load_networks(checkpoint, cfg))
    raise ConfigError(f"unknown predictor '{name}' (known: {', '.join(PREDICTORS)})")


class EpisodeRunner:
    """One environment plus the policy (and predictor) under evaluation; plays given scenarios.

    Built the same way in this process and in each Ray evaluation actor, so a fan-out over K
    actors plays exactly the episodes a local evaluation plays.
    """

    def __init__(
        self,
        cfg: Config,
        policy_name: str,
        suite_name: str,
        predictor_name: str | None = None,
        checkpoint: Path | bytes | None = None,
        compare_offline: Path | bytes | None = None,
    ) -> None:
        InferenceSettings(threads=1).apply()
        self.policy, self.predictor, self.reported = build_policy(
            cfg, policy_name, predictor_name, checkpoint, compare_offline
        )
        self.label = policy_name + (f" + {predictor_name}" if predictor_name else "")
        self.env = DrivingEnv(cfg, load_suite(suite_name), expert_cache=ExpertCache(cfg.scenario))

    def run(
        self,
        scenarios: list[Scenario],
        progress: bool = False,
        desc: str = "",
        render: Path | None = None,
        render_episodes: int = 0,
    ) -> list[EpisodeResult]:
        """Play the scenarios in order; with `render`, the first `render_episodes` are also drawn
        frame by frame into render/SCENARIO/ and render/SCENARIO.gif."""
        from actors.render import EpisodeRecorder

        results: list[EpisodeResult] = []
        bar = tqdm(scenarios, desc=desc, unit="ep", disable=not progress)
        for i, scenario in enumerate(bar):
            recorder = None
            if render is not None and i < render_episodes:
                recorder = EpisodeRecorder(render / str(scenario).replace(":", "-"), self.label)
            on_step = recorder.on_step if recorder is not None else None
            results.append(run_episode(self.env, self.policy, scenario, self.predictor, on_step))
            if recorder is not None:
                recorder.close()
            bar.set_postfix(success=f"{sum(r.success for r in results) / len(results):.2f}")
        return results


def build_policy(
    cfg: Config,
    policy_name: str,
    predictor_name: str | None,
    checkpoint: Path | bytes | None,
    compare_offline: Path | bytes | None = None,
) -> tuple[Policy, Predictor | None, str | None]:
    """The policy, its predictor, and what the report calls the predictions (None: none reported);
    `compare_offline`: an offline checkpoint whose predictions a belief variant also records."""
    if predictor_name in ATTENTION_PREDICTORS:
        # `--predictor mtr` reads a checkpoint whose decoder is MTR-style; a variant plans with it
        if checkpoint is None:
            raise ConfigError(f"--predictor {predictor_name} needs --checkpoint PATH (trained with model.predictor)")
        decoder: Literal["mtr", "gameformer"] = "mtr" if predictor_name == "mtr" else "gameformer"
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, predictor=decoder))
        if policy_name in VARIANTS:
            policy, predictor, _ = build_policy(cfg, policy_name, None, checkpoint, compare_offline)
            return policy, predictor, predictor_name
        predictor_name = "checkpoint"
    if policy_name in VARIANTS:
        # a learned variant predicts (beliefs) and acts with one set of weights
        if checkpoint is None:
            raise ConfigError(f"--policy {policy_name} needs --checkpoint PATH")
        if predictor_name is not None:
            raise ConfigError(f"--policy {policy_name} predicts with its own networks; drop --predictor")
        variant = get_variant(policy_name)
        offline = load_offline_model(cfg, compare_offline) if compare_offline is not None else None
        agent = LearnedAgent(cfg, variant, load_networks(checkpoint, cfg), offline=offline)
        return agent, agent, build_policy_label(policy_name, predictor_name)
    policy = make_policy(policy_name, cfg)
    predictor = make_predictor(predictor_name, cfg, checkpoint)
    if policy_name in ("mcts", "dipp") and predictor is None:
        raise ConfigError(f"--policy {policy_name} needs --predictor (log, route, cv or checkpoint)")
    return policy, predictor, predictor_name


def evaluate(
    cfg: Config,
    policy_name: str,
    suite_name: str,
    episodes: int,
    progress: bool = True,
    predictor_name: str | None = None,
    checkpoint: Path | None = None,
    num_actors: int = 0,
    render: Path | None = None,
    render_episodes: int = 1,
    compare_offline: Path | None = None,
    start: int = 0,
) -> dict[str, Any]:
    """The report of `episodes` admitted scenarios of a suite from its candidate `start` on;
    `num_actors` > 0 fans out over Ray actors.
    `render` (this process only) draws the first `render_episodes` episodes into that folder.
    `compare_offline` (an offline checkpoint): a belief variant's report adds that model's
    prediction metrics on the same steps (`offline_minADE`, `offline_consistency`, `offline_score_accuracy`)."""
    suite = load_suite(suite_name)
    scenarios = admitted_scenarios(suite, episodes, ExpertCache(cfg.scenario), start)
    if num_actors > 0:
        results, reported = _evaluate_on_ray(
            cfg, policy_name, suite_name, scenarios, predictor_name, checkpoint, num_actors, progress, compare_offline
        )
    else:
        runner = EpisodeRunner(cfg, policy_name, suite_name, predictor_name, checkpoint, compare_offline)
        desc = f"{policy_name} on {suite.name}"
        results, reported = runner.run(scenarios, progress, desc, render, render_episodes), runner.reported
    report: dict[str, Any] = {"policy": policy_name, "suite": suite.name, "traffic": cfg.scenario.traffic}
    if policy_name in VARIANTS and get_variant(policy_name).prior == "q":
        report["prior_temperature"] = cfg.model.prior_temperature  # what the root prior was planned at
    if checkpoint is not None:
        trained = load_checkpoint(checkpoint).config.scenario.traffic
        report["checkpoint_traffic"] = trained
        if trained != cfg.scenario.traffic:
            report["warning"] = (
                f"the checkpoint was trained in '{trained}' traffic and is evaluated in '{cfg.scenario.traffic}'"
            )
    if compare_offline is not None:
        report["offline_model"] = Path(compare_offline).name  # which model, not where it was on disk
    report.update(summary(results, reported, cfg.scenario.traffic == "replay", compare_offline is not None))
    report["scenarios"] = [r.row() for r in results]
    return report


def _evaluate_on_ray(
    cfg: Config,
    policy_name: str,
    suite_name: str,
    scenarios: list[Scenario],
    predictor_name: str | None,
    checkpoint: Path | None,
    num_actors: int,
    progress: bool,
    compare_offline: Path | None,
) -> tuple[list[EpisodeResult], str | None]:
    """Scenario k goes to actor k mod K; results come back in scenario order."""
    import ray

    # the checkpoint travels as bytes, so actors on other machines need no shared disk
    blob = Path(checkpoint).read_bytes() if checkpoint is not None else None
    offline = Path(compare_offline).read_bytes() if compare_offline is not None else None
    remote = ray.remote(EpisodeRunner).options(num_cpus=cfg.distributed.actor_num_cpus, scheduling_strategy="SPREAD")
    k = min(num_actors, len(scenarios))
    args = (cfg, policy_name, suite_name, predictor_name, blob, offline)
    actors: list[Any] = [remote.remote(*args) for _ in range(k)]
    shares = [scenarios[i::k] for i in range(k)]
    pending = {a.run.remote(share): i for i, (a, share) in enumerate(zip(actors, shares, strict=True))}
    done: dict[int, list[EpisodeResult]] = {}
    bar = tqdm(
        total=len(scenarios), desc=f"{policy_name} on {suite_name} ({k} actors)", unit="ep", disable=not progress
    )
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        i = pending.pop(ready[0])
        done[i] = ray.get(ready[0])
        bar.update(len(done[i]))
    bar.close()
    reported = build_policy_label(policy_name, predictor_name)
    results = [done[i % k][i // k] for i in range(len(scenarios))]
    for a in actors:
        ray.kill(a)
    return results, reported


def build_policy_label(policy_name: str, predictor_name: str | None) -> str | None:
    """What `build_policy` reports as the predictions, without building anything."""
    if policy_name in VARIANTS:
        variant = get_variant(policy_name)
        # the DQN agent only reads Q off the encoder and predicts no trajectories (the paper's "--")
        if not variant.search:
            return None
        if predictor_name in ATTENTION_PREDICTORS:
            return predictor_name
        return "model" if variant.belief == "offline" else "belief"
    return predictor_name


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m distributed.evaluate", description=__doc__)
    p.add_argument("--config", type=Path, default=None, help="YAML config (default: built-in defaults)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.add_argument(
        "--policy",
        required=True,
        help=f"one of: {', '.join(sorted(POLICIES))}, or a learned variant: {', '.join(VARIANTS)}",
    )
    p.add_argument(
        "--predictor",
        choices=PREDICTORS,
        default=None,
        help="what the planner believes (and what prediction metrics measure)",
    )
    p.add_argument("--checkpoint", type=Path, default=None, help="model checkpoint for --predictor checkpoint")
    p.add_argument("--suite", default=None, help="suite name (configs/suites) or path to a suite YAML")
    p.add_argument("--episodes", type=int, default=None, help="episodes (default: evaluation.episodes)")
    p.add_argument("--out", type=Path, required=True, help="output directory for report.json / report.md")
    p.add_argument("--num-actors", type=int, default=0, help="fan episodes out over this many Ray actors")
    p.add_argument("--address", default=None, help="with --num-actors: a running Ray cluster (default: start one)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--render", type=Path, default=None, help="draw episodes (PNG frames and a GIF) into this folder")
    p.add_argument("--render-episodes", type=int, default=1, help="with --render: how many episodes to draw")
    p.add_argument(
        "--compare-offline",
        type=Path,
        default=None,
        metavar="CHECKPOINT",
        help="an offline model whose minADE, consistency and score accuracy a belief variant's report adds, "
        "measured on the same steps (offline_*); it predicts every step too, so decisions look slower",
    )
    args = p.parse_args(argv)
    InferenceSettings(threads=1).apply()  # batch-1 inference, as in the actors
    try:
        if args.policy in VARIANTS:
            refuse_overridden(get_variant(args.policy), args.set)
        # the checkpoint fixes the model and observation sizes; a config need not repeat them
        cfg = run_config(args.config, args.set, args.checkpoint, free=("model.predictor",))
        suite = args.suite or cfg.evaluation.suite
        episodes = cfg.evaluation.episodes if args.episodes is None else args.episodes
        if episodes < 1:
            raise ConfigError(f"--episodes must be at least 1, got {episodes}")
        if args.num_actors < 0:
            raise ConfigError(f"--num-actors must be 0 (this process) or more, got {args.num_actors}")
        if args.render is not None and (args.num_actors > 0 or args.render_episodes < 1):
            raise ConfigError(
                "--render draws in this process: use it without --num-actors, with --render-episodes >= 1"
            )
        with connected(args.num_actors, args.address):
            report = evaluate(
                cfg,
                args.policy,
                suite,
                episodes,
                not args.no_progress,
                args.predictor,
                args.checkpoint,
                args.num_actors,
                args.render,
                args.render_episodes,
                args.compare_offline,
            )
    except (ConfigError, CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if "warning" in report:
        print(f"warning: {report['warning']}", file=sys.stderr)
    write_report(report, args.out)
    keys = ("success_rate", "task_time", "log_divergence", "episode_reward", "decision_ms_median", *PREDICTION_KEYS)
    print(json.dumps({k: report[k] for k in ("policy", "suite", "episodes", *keys, "reaction_steps")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
