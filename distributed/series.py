"""What a run learned, as a paired series: its kept weights evaluated on the same scenarios.

    python -m distributed.series RUN [--policy P] [--control REPORT.json] [--config C] [--suite test]
                                 [--episodes 100] [--num-actors 2] [--set KEY=VALUE]
                                 [--temperatures 1 3 10 30 100] [--tune-episodes 30]

A run keeps its weights at `training.keep_steps` (RUN/checkpoints/step-N.pt); each of them and its
last checkpoint is evaluated with the run's variant (or `--policy`) on the same admitted scenarios
into RUN/series/POLICY_SUITE_EPISODES/NAME/ (an evaluation already there is kept, so a stopped
series resumes). A variant with the DQN prior plans each checkpoint at the tau
`distributed.tune_prior` chooses for it on held-out `online` scenarios (`--temperatures`,
`--tune-episodes`; never `test`), recorded as NAME/prior_tuning.json: what Q has learned by then
guides the search as far as held-out play says it should, rather than at the trained tau.
Then, per checkpoint: success and reward, and their differences with standard
errors to the first kept checkpoint (the run's start) and, with `--control`, to a report of a
policy that learns nothing on the same scenarios (`distributed.evaluate`, e.g. MCTS with the run's
start model). Scenario by scenario, so the differences are what learning changed, not which
scenarios were drawn; `distributed.results` pools several seeds' series the same way
(`over_seeds`). Writes series.json and series.md beside the evaluations, and prints the markdown.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from common.config import Config, ConfigError
from common.variants import VARIANTS, get_variant, refuse_overridden
from distributed.cluster import connected
from distributed.evaluate import evaluate
from distributed.learner_service import kept_weights
from distributed.report import write_report
from distributed.tune_prior import TEMPERATURES, check_candidates, tune
from learner.checkpoint import CheckpointError, load_checkpoint, run_config
from learner.models.networks import InferenceSettings


def kept_checkpoints(run: Path) -> list[tuple[str, Path]]:
    """(name, path) of a run's kept weights in step order, then its last checkpoint (named by its
    env steps in `main`, so that a run trained further gets its new last one evaluated)."""
    folder = run / "checkpoints"
    found = [(p.stem, p) for _, p in kept_weights(folder)]
    if (folder / "last.pt").is_file():
        found.append(("last", folder / "last.pt"))
    if not found:
        raise ValueError(f"{run} holds no kept weights (checkpoints/step-N.pt) and no checkpoints/last.pt")
    return found


def read_run(folder: Path) -> Run:
    """A series as `main` wrote it into `folder` (its series.json and each checkpoint's report)."""
    kept = json.loads((folder / "series.json").read_text())["checkpoints"]
    return [(c["name"], c["env_steps"], json.loads((folder / c["name"] / "report.json").read_text())) for c in kept]


def series_folder(run: Path, policy: str, suite: str, episodes: int) -> Path:
    """Where a run's series of `policy` on `episodes` scenarios of `suite` goes."""
    return run / "series" / f"{policy}_{Path(suite).stem}_{episodes}"


def last_written(run: Path) -> int | None:
    """When the run's last checkpoint was written (ns), None without one: a series made before
    the run trained further is out of date."""
    last = run / "checkpoints" / "last.pt"
    return last.stat().st_mtime_ns if last.is_file() else None


def up_to_date(run: Path, folder: Path) -> bool:
    """Whether `folder` (`series_folder`) holds a series of the run as it is now."""
    path = folder / "series.json"
    return path.is_file() and json.loads(path.read_text()).get("last_written") == last_written(run)


def to_evaluate(run: Path) -> list[tuple[str, Path, int, str]]:
    """(name, path, env steps, variant) of the checkpoints a series evaluates: the kept ones, then
    the last as `last-STEPS`, unless it holds the same weights as the last kept one (nothing was
    committed, so nothing learned, after it)."""
    found = []
    for name, path in kept_checkpoints(run):
        steps, variant = clock_of(path)
        found.append((f"last-{steps}" if name == "last" else name, path, steps, variant))
    if len(found) > 1 and found[-1][0].startswith("last-") and found[-1][2] == found[-2][2]:
        found.pop()
    return found


def tuned_prior(
    cfg: Config, policy: str, path: Path, out: Path, temperatures: tuple[float, ...], episodes: int, num_actors: int
) -> Config:
    """`cfg` at the tau chosen for checkpoint `path` on held-out scenarios, tuned once: the sweep
    is kept in `out`/prior_tuning.json (float keys as a list) and read back on resuming."""
    record = out / "prior_tuning.json"
    if record.is_file():
        tau = float(json.loads(record.read_text())["prior_temperature"])
    else:
        tuning = tune(cfg, policy, path, temperatures, episodes, num_actors)
        tau = tuning["prior_temperature"]
        found = [{"prior_temperature": t, **figures} for t, figures in tuning.pop("found").items()]
        out.mkdir(parents=True, exist_ok=True)
        record.write_text(json.dumps({**tuning, "found": found}, indent=2) + "\n")
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, prior_temperature=tau))


def clock_of(path: Path) -> tuple[int, str]:
    """A checkpoint's env steps (the run's clock when it was written) and its variant."""
    ck = load_checkpoint(path)
    steps = ck.metadata.get("env_steps", ck.state.get("service", {}).get("env_steps"))
    if steps is None:
        raise CheckpointError(f"{path} records no env steps: not a checkpoint of an online run")
    return int(steps), str(ck.state.get("variant", ""))


Run = list[tuple[str, int, dict[str, Any]]]
"""One run's series: (checkpoint name, env steps, report) in step order, its start first."""


def same_name(name: str) -> str:
    """What names a checkpoint across seeds: its kept step, or `last`."""
    return "last" if name.startswith("last-") else name


def pooled_difference(bases: list[dict[str, Any]], others: list[dict[str, Any]], key: str) -> dict[str, float]:
    """Over the scenarios every report played: per scenario the mean over seeds of other - base in
    `key` (`success`, `reward`), then its mean and standard error over scenarios."""
    rows = [{r["scenario"]: float(r[key]) for r in rep["scenarios"]} for rep in (*bases, *others)]
    common = sorted(set.intersection(*(set(r) for r in rows)))
    if not common:
        raise ValueError("the series' reports share no scenario")
    n = len(bases)
    d = np.array([np.mean([rows[n + i][sc] - rows[i][sc] for i in range(n)]) for sc in common])
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
    return {"difference": float(d.mean()), "se": se, "scenarios": len(common)}


def over_seeds(runs: list[Run], control: dict[str, Any] | None) -> list[dict[str, Any]]:
    """The checkpoints every seed's run kept, in step order: their mean success and reward over
    seeds, and the differences to each run's own start and to `control`, pooled over seeds
    scenario by scenario (`pooled_difference`)."""
    names = [same_name(n) for n, _, _ in runs[0]]
    names = [k for k in names if all(k in {same_name(n) for n, _, _ in run} for run in runs)]
    starts = [run[0][2] for run in runs]
    out = []
    for k in names:
        picked = [next((steps, rep) for n, steps, rep in run if same_name(n) == k) for run in runs]
        reports = [rep for _, rep in picked]
        row: dict[str, Any] = {"checkpoint": k, "env_steps": [steps for steps, _ in picked], "seeds": len(runs)}
        if any("prior_temperature" in r for r in reports):
            row["prior_temperature"] = [r.get("prior_temperature") for r in reports]  # per seed
        for key, field in (("success", "success_rate"), ("reward", "episode_reward")):
            row[key] = float(np.mean([r[field] for r in reports]))
            row[f"{key}_vs_start"] = pooled_difference(starts, reports, key)
            if control is not None:
                row[f"{key}_vs_control"] = pooled_difference([control] * len(runs), reports, key)
        out.append(row)
    return out


def markdown_over_seeds(rows: dict[str, list[dict[str, Any]]]) -> str:
    """One table per row name of `over_seeds` results."""
    lines = []
    for name, entries in rows.items():
        control = "success_vs_control" in entries[0]
        taus = "prior_temperature" in entries[0]
        head = (
            "| checkpoint | env steps |"
            + (" τ |" if taus else "")
            + " success | reward | success − start | reward − start |"
        )
        seeds = entries[0]["seeds"]
        how = f"{seeds} seeds, differences pooled" if seeds > 1 else "differences paired"
        lines += [f"**{name}** ({how} scenario by scenario, ± s.e.)", ""]
        lines += [head + (" success − control | reward − control |" if control else "")]
        lines += ["|---" * ((8 if control else 6) + taus) + "|"]
        for e in entries:
            lo, hi = min(e["env_steps"]), max(e["env_steps"])
            cells = [e["checkpoint"], str(lo) if lo == hi else f"{lo}–{hi}"]
            if taus:
                cells.append(" / ".join("—" if t is None else f"{t:g}" for t in e["prior_temperature"]))
            cells += [f"{e['success']:.3f}", f"{e['reward']:.1f}"]
            pairs = ["success_vs_start", "reward_vs_start"] + (
                ["success_vs_control", "reward_vs_control"] if control else []
            )
            cells += [f"{e[p]['difference']:+.3f} ± {e[p]['se']:.3f}" for p in pairs]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="a run directory of `distributed.launch`")
    p.add_argument("--policy", default=None, help="evaluate as this variant (default: the run's own)")
    p.add_argument("--control", type=Path, default=None, help="a report.json of a policy that learns nothing")
    p.add_argument("--config", type=Path, default=None, help="evaluation config, as for distributed.evaluate")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    p.add_argument("--suite", default=None, help="suite (default: evaluation.suite)")
    p.add_argument("--episodes", type=int, default=None, help="scenarios (default: evaluation.episodes)")
    p.add_argument("--num-actors", type=int, default=0, help="fan each evaluation out over this many Ray actors")
    p.add_argument("--address", default=None, help="with --num-actors: a running Ray cluster (default: start one)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--temperatures", type=float, nargs="+", default=list(TEMPERATURES), help="candidate taus of a DQN prior"
    )
    p.add_argument("--tune-episodes", type=int, default=30, help="held-out online scenarios per candidate tau")
    args = p.parse_args(argv)
    InferenceSettings(threads=1).apply()  # batch-1 inference, as in the actors
    reports: Run = []
    try:
        found = to_evaluate(args.run)
        policy = args.policy or found[0][3]
        if policy not in VARIANTS:
            raise ConfigError(f"--policy {policy!r} is not a learned variant (known: {', '.join(VARIANTS)})")
        refuse_overridden(get_variant(policy), args.set)
        tuned = get_variant(policy).prior == "q"
        if tuned:
            check_candidates(args.temperatures, args.tune_episodes, "--tune-episodes")
        control = json.loads(args.control.read_text()) if args.control is not None else None
        first = run_config(args.config, args.set, found[0][1], free=("model.predictor",)).evaluation
        suite = args.suite or first.suite
        episodes = first.episodes if args.episodes is None else args.episodes
        if episodes < 1:
            raise ConfigError(f"--episodes must be at least 1, got {episodes}")
        folder = series_folder(args.run, policy, suite, episodes)
        with connected(args.num_actors, args.address):
            for name, path, steps, _ in found:
                out = folder / name
                if not (out / "report.json").is_file():
                    cfg = run_config(args.config, args.set, path, free=("model.predictor",))
                    if tuned:
                        taus = tuple(args.temperatures)
                        cfg = tuned_prior(cfg, policy, path, out, taus, args.tune_episodes, args.num_actors)
                    report = evaluate(cfg, policy, suite, episodes, not args.no_progress, None, path, args.num_actors)
                    write_report(report, out)
                reports.append((name, steps, json.loads((out / "report.json").read_text())))
        result: dict[str, Any] = {
            "policy": policy,
            "suite": suite,
            "control": None if control is None else control["policy"],
            "last_written": last_written(args.run),
            "checkpoints": [{"name": name, "env_steps": steps} for name, steps, _ in reports],
            "rows": over_seeds([reports], control),
        }
    except (ConfigError, CheckpointError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    (folder / "series.json").write_text(json.dumps(result, indent=2) + "\n")
    text = markdown_over_seeds({f"{policy}, {args.run.name}": result["rows"]})
    (folder / "series.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
