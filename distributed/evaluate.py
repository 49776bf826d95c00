"""Evaluate a policy on a suite of scenarios.

    python -m distributed.evaluate --policy idm --suite test --episodes N --out DIR


Writes DIR/report.json (keys in DESIGN.md; prediction metrics null for policies that predict
nothing) and DIR/report.md (summary plus one row per episode).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from actors.env import DrivingEnv
from actors.episode import EpisodeResult, run_episode
from actors.expert import ExpertCache, admitted_scenarios
from actors.policies import POLICIES, make_policy
from actors.scenarios import load_suite
from common.config import Config, ConfigError, load_config
from learner.metrics import PREDICTION_KEYS, task_metrics


def evaluate(cfg: Config, policy_name: str, suite_name: str, episodes: int, progress: bool = True) -> dict[str, Any]:
    suite = load_suite(suite_name)
    policy = make_policy(policy_name, cfg)
    cache = ExpertCache(cfg.scenario)
    env = DrivingEnv(cfg, suite, expert_cache=cache)
    scenarios = admitted_scenarios(suite, episodes, cache)
    results: list[EpisodeResult] = []
    bar = tqdm(scenarios, desc=f"{policy_name} on {suite.name}", unit="ep", disable=not progress)
    for scenario in bar:
        results.append(run_episode(env, policy, scenario))
        bar.set_postfix(success=f"{sum(r.success for r in results) / len(results):.2f}")
    report: dict[str, Any] = {"policy": policy_name, "suite": suite.name}
    report.update(task_metrics(results))
    report.update({k: None for k in PREDICTION_KEYS})
    report["scenarios"] = [r.row() for r in results]
    return report


def write_report(report: dict[str, Any], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2))
    summary = [k for k in report if k not in ("scenarios",)]
    lines = [f"# Evaluation: {report['policy']} on {report['suite']}", "", "| metric | value |", "|---|---|"]
    lines += [f"| {k} | {_fmt(report[k])} |" for k in summary]
    rows = report["scenarios"]
    if rows:
        cols = list(rows[0])
        lines += ["", "## Episodes", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(_fmt(r[c]) for c in cols) + " |" for r in rows]
    (out / "report.md").write_text("\n".join(lines) + "\n")


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m distributed.evaluate", description=__doc__)
    p.add_argument("--config", type=Path, default=None, help="YAML config (default: built-in defaults)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.add_argument("--policy", required=True, help=f"one of: {', '.join(sorted(POLICIES))}")
    p.add_argument("--suite", default=None, help="suite name (configs/suites) or path to a suite YAML")
    p.add_argument("--episodes", type=int, default=None, help="episodes (default: evaluation.episodes)")
    p.add_argument("--out", type=Path, required=True, help="output directory for report.json / report.md")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    try:
        cfg = load_config(args.config, args.set)
        suite = args.suite or cfg.evaluation.suite
        episodes = args.episodes or cfg.evaluation.episodes
        if episodes < 1:
            raise ConfigError(f"--episodes must be at least 1, got {episodes}")
        report = evaluate(cfg, args.policy, suite, episodes, progress=not args.no_progress)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_report(report, args.out)
    keys = ("success_rate", "task_time", "log_divergence", "episode_reward", "decision_ms_median")
    print(json.dumps({k: report[k] for k in ("policy", "suite", "episodes", *keys)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
