"""Tables, findings and training curves from the experiments' reports.

    python -m distributed.results configs/experiments/table*.yaml --runs runs/results --out docs/results/replay
    python -m distributed.results configs/experiments/reactive/table*.yaml --raw docs/results/reactive/raw \
        --out docs/results/reactive --blocks reactive/ --no-plots

For each spec: OUT/SPEC.json maps every row name to the mean over seeds of its report.json fields
(with `std`, `seeds`, the evaluations it came from and the paper's numbers), and each evaluation's
report is copied to OUT/raw/ so the table can be recomputed from what is committed. Then
OUT/findings.json tests the paper's claims on these numbers (configs/experiments/findings.yaml), OUT/fig4.png draws the
training curves (from the runs' greedy probes where every run has them, else from the training
episodes), and the tables in docs/RESULTS.md between `<!-- SPEC -->` markers (`<!-- PREFIXSPEC -->`
with `--blocks PREFIX`: one page holds the runs of both traffic worlds) are rewritten from the JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import sys
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from common.config import ConfigError
from distributed.findings import VERDICTS, check_findings, load_raw
from distributed.series import markdown_over_seeds, over_seeds, read_run, series_folder
from distributed.specs import (
    Row,
    Spec,
    control_evaluation,
    eval_dir,
    load_spec,
    row_seeds,
    spec_config,
    train_dir,
    trained_policies,
)
from learner.metrics import PREDICTION_KEYS, TASK_KEYS

OFFLINE_KEYS = tuple(f"offline_{k}" for k in PREDICTION_KEYS)
"""A belief row's offline model measured on the same steps (`distributed.evaluate --compare-offline`)."""
METRICS = (*TASK_KEYS, *PREDICTION_KEYS, *OFFLINE_KEYS, "decision_ms_median", "decision_ms_p95", "prior_entropy")


def raw_name(row: Row, seed: int) -> str:
    return eval_dir(Path(), row, seed).name


def row_entry(
    spec: Spec, row: Row, reports: list[dict[str, Any]], names: list[str], seeds: list[int]
) -> dict[str, Any]:
    """Mean and sample std over seeds of each metric (None where the row predicts nothing)."""
    entry: dict[str, Any] = {"policy": row.policy, "set": list(row.set)}
    std: dict[str, float | None] = {}
    for k in METRICS:
        vals = [r[k] for r in reports if r.get(k) is not None]
        entry[k] = float(np.mean(vals)) if vals else None
        std[k] = float(np.std(vals, ddof=1)) if len(vals) > 1 else (0.0 if vals else None)
    entry.update(
        std=std,
        seeds=seeds,
        deterministic=not row.trains,
        episodes=reports[0]["episodes"],
        suite=reports[0]["suite"],
        reports=[f"raw/{n}.json" for n in names],
        paper=spec.paper.get(row.name, {}),
    )
    return entry


def collect(spec: Spec, runs: Path, out: Path, allow_missing: bool = False, raw: Path | None = None) -> dict[str, Any]:
    """The spec's table from runs/ (or, with `raw`, from a folder of the raw reports a previous
    collect wrote); a missing evaluation is an error, or with `allow_missing` left out (the row's
    `seeds` then say which it has; a row with none is still an error)."""
    table: dict[str, Any] = {}
    (out / "raw").mkdir(parents=True, exist_ok=True)
    for row in spec.rows:
        reports, names, seeds = [], [], []
        for seed in row_seeds(spec, row):
            f = raw / f"{raw_name(row, seed)}.json" if raw is not None else eval_dir(runs, row, seed) / "report.json"
            if not f.is_file():
                if allow_missing:
                    continue
                raise FileNotFoundError(f"{f} is missing: run python -m distributed.experiments {spec.name}")
            report = json.loads(f.read_text())
            reports.append(report)
            names.append(raw_name(row, seed))
            seeds.append(seed)
            (out / "raw" / f"{names[-1]}.json").write_text(json.dumps(report, indent=1))
        if not reports:
            raise FileNotFoundError(f"{spec.name} '{row.name}': no evaluation in {runs / 'eval'}")
        table[row.name] = row_entry(spec, row, reports, names, seeds)
    return table


def collect_series(
    spec: Spec, runs: Path | None, out: Path, allow_missing: bool = False, raw: Path | None = None
) -> dict[str, Any]:
    """The spec's series rows pooled over seeds (`distributed.series.over_seeds`), from each
    training run's series (or, with `raw`, from the copies a previous collect kept), which are
    copied to OUT/raw/series/ so the table can be recomputed from what is committed. A missing
    series is an error, or with `allow_missing` left out; raw reports kept before runs kept
    their weights have none, and give no series."""
    if not spec.series:
        return {}
    if raw is not None and not (raw / "series").is_dir():
        print(f"note: {raw} holds no series (kept before runs kept their weights)", file=sys.stderr)
        return {}
    evaluation = spec_config(spec).evaluation
    control_name = control_evaluation(spec, Path()).name
    control = json.loads((out / "raw" / f"{control_name}.json").read_text())  # copied by `collect`
    table = {}
    for row in (r for r in spec.rows if r.name in spec.series):
        seeds = []
        for seed in spec.seeds:
            name = f"{row.run}-s{seed}"
            if raw is not None:
                src = raw / "series" / name
            else:
                assert runs is not None
                src = series_folder(train_dir(runs, row.run, seed), row.policy, evaluation.suite, evaluation.episodes)
            if not (src / "series.json").is_file():
                if allow_missing:
                    continue
                raise FileNotFoundError(f"{src / 'series.json'} is missing: run python -m distributed.experiments")
            seeds.append(read_run(src))
            if raw is None:
                shutil.copytree(src, out / "raw" / "series" / name, dirs_exist_ok=True)
        if seeds:
            table[row.name] = over_seeds(seeds, control)
    return table


# ---- markdown -------------------------------------------------------------------------------

COLUMNS = {
    "table1": (*TASK_KEYS, *PREDICTION_KEYS, "prior_entropy"),
    "table2": ("success_rate", "episode_reward", "log_divergence", "decision_ms_median"),
    "table3": ("success_rate", "episode_reward", "log_divergence"),
}
HEADERS = {
    "success_rate": "Success",
    "task_time": "Task time",
    "log_divergence": "Log div.",
    "episode_reward": "Reward",
    "minADE": "minADE",
    "consistency": "Consistency",
    "score_accuracy": "Score acc.",
    "decision_ms_median": "Runtime (ms)",
    "prior_entropy": "Prior entropy",
}


def _cell(entry: dict[str, Any], k: str) -> str:
    v, s = entry.get(k), entry["std"].get(k)
    if v is None:
        return "–"
    digits = 2 if k in ("success_rate", "task_time", "episode_reward", "decision_ms_median") else 3
    ours = f"{v:.{digits}f}" + (f" ± {s:.{digits}f}" if len(entry["seeds"]) > 1 else "")
    p = entry["paper"].get(k)
    return ours + (f" ({p:g})" if p is not None else "")


def markdown_table(name: str, table: dict[str, Any]) -> str:
    cols = COLUMNS.get(name, METRICS)
    lines = ["| Row | " + " | ".join(HEADERS[c] for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for row, entry in table.items():
        mark = " †" if entry["deterministic"] else ""
        lines.append(f"| {row}{mark} | " + " | ".join(_cell(entry, c) for c in cols) + " |")
    return "\n".join(lines)


def markdown_findings(found: list[dict[str, Any]]) -> str:
    lines = [
        "| Claim | Metric | Ours (claimed better, or alike, vs the other) | Difference ± s.e. | Verdict | Paper |",
        "|---" * 6 + "|",
    ]
    for f in found:
        a, b = f["ours"]
        pa, pb = f["paper"]
        paper = f"{pa:g} vs {pb:g}" if pa is not None and pb is not None else "–"
        lines.append(
            f"| {f['claim']} | {f['metric']} | {a:.3f} vs {b:.3f} | {f['difference']:+.3f} ± "
            f"{f['standard_error']:.3f} ({f['test']}) | **{f['verdict']}** | {paper} |"
        )
    return "\n".join(lines)


def belief_ratios(table: dict[str, Any], results: Path) -> dict[str, dict[str, list[float]]]:
    """For each row whose evaluations measured its offline model on the same steps: each
    prediction metric's belief ÷ offline ratio, one per evaluation (seed)."""
    out: dict[str, dict[str, list[float]]] = {}
    for row, entry in table.items():
        if entry.get("offline_consistency") is None:
            continue
        reports = load_raw(results, entry)
        out[row] = {
            k: [r[k] / r[f"offline_{k}"] for r in reports if r.get(k) is not None and r.get(f"offline_{k}")]
            for k in PREDICTION_KEYS
        }
    return out


def markdown_belief(table: dict[str, Any], ratios: dict[str, dict[str, list[float]]]) -> str:
    """The belief against the offline model it started from, on the same steps of the same episodes:
    both values (mean over seeds) and the ratio's mean ± std over seeds."""
    lines = [
        "| Row | " + " | ".join(f"{HEADERS[k]}: belief / offline (ratio)" for k in PREDICTION_KEYS) + " |",
        "|---" * (len(PREDICTION_KEYS) + 1) + "|",
    ]
    for row, per in ratios.items():
        cells = []
        for k in PREDICTION_KEYS:
            r = np.array(per[k])
            spread = f" ± {r.std(ddof=1):.2f}" if len(r) > 1 else ""
            cells.append(f"{table[row][k]:.3f} / {table[row][f'offline_{k}']:.3f} ({r.mean():.2f}{spread}×)")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_beside(found: list[dict[str, Any]], other: list[dict[str, Any]], here: str, there: str) -> str:
    """Each claim's verdict in this run beside its verdict in another run's findings (by claim and
    metric: one claim is often judged on two)."""
    theirs = {(f["claim"], f["metric"]): f for f in other}

    def cell(f: dict[str, Any] | None) -> str:
        if f is None:
            return "–"
        return f"**{f['verdict']}** ({f['difference']:+.3f} ± {f['standard_error']:.3f})"

    lines = [f"| Claim | Metric | {here} | {there} |", "|---" * 4 + "|"]
    for f in found:
        lines.append(f"| {f['claim']} | {f['metric']} | {cell(f)} | {cell(theirs.get((f['claim'], f['metric'])))} |")
    return "\n".join(lines)


def _between(body: str, m: re.Match[str]) -> str:
    return m.group(1) + body + "\n" + m.group(2)


def fill_markers(doc: Path, blocks: dict[str, str]) -> None:
    """Replace the text between `<!-- NAME -->` and `<!-- /NAME -->` for each block in the doc."""
    text = doc.read_text()
    for name, body in blocks.items():
        pattern = re.compile(rf"(<!-- {re.escape(name)} -->\n).*?(<!-- /{re.escape(name)} -->)", re.S)
        if not pattern.search(text):
            raise ConfigError(f"{doc}: no <!-- {name} --> … <!-- /{name} --> block to fill")
        # a function replacement, so backslashes in the body are not read as group references
        text = pattern.sub(partial(_between, body), text)
    doc.write_text(text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m distributed.results", description=__doc__)
    p.add_argument("specs", nargs="+", type=Path)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--runs", type=Path, help="the --out of distributed.experiments")
    src.add_argument(
        "--raw", type=Path, help="rebuild from the raw reports a previous run kept (docs/results/WORLD/raw)"
    )
    p.add_argument("--out", type=Path, default=Path("docs/results/replay"))
    p.add_argument("--doc", type=Path, default=Path("docs/RESULTS.md"), help="markdown with blocks to fill")
    p.add_argument(
        "--blocks",
        default="",
        metavar="PREFIX",
        help="the doc's blocks are named PREFIX + table / findings name (one doc holds several runs)",
    )
    p.add_argument(
        "--beside",
        type=Path,
        default=None,
        metavar="FINDINGS",
        help="another run's findings.json: fill the PREFIXbeside block with each claim's verdict in both",
    )
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--allow-missing", action="store_true", help="tables from the evaluations that exist")
    args = p.parse_args(argv)
    try:
        if args.raw is not None and not args.no_plots:
            raise ConfigError("--raw rebuilds the tables and findings; the training curves need --runs (or --no-plots)")
        specs = [load_spec(s) for s in args.specs]
        tables: dict[str, Any] = {}
        for spec in specs:
            tables[spec.name] = collect(spec, args.runs, args.out, args.allow_missing, args.raw)
            (args.out / f"{spec.name}.json").write_text(json.dumps(tables[spec.name], indent=2))
        found = check_findings(tables, args.out)
        (args.out / "findings.json").write_text(json.dumps(found, indent=2))
        blocks = {args.blocks + name: markdown_table(name, t) for name, t in tables.items()}
        blocks[args.blocks + "findings"] = markdown_findings(found)
        for spec in specs:
            learned = collect_series(spec, args.runs, args.out, args.allow_missing, args.raw)
            if learned:
                (args.out / f"{spec.name}_series.json").write_text(json.dumps(learned, indent=1))
                text = markdown_over_seeds(learned)
                if not args.no_plots:
                    from distributed.plots import series_curves

                    png = args.out / f"fig4_{spec.name}_series.png"
                    series_curves(learned, png)
                    text += f"\n![What learning changes]({os.path.relpath(png, args.doc.resolve().parent)})\n"
                blocks[args.blocks + f"{spec.name}series"] = text
        ratios = belief_ratios(tables.get("table1", {}), args.out)
        if ratios:
            (args.out / "belief.json").write_text(json.dumps(ratios, indent=1))
            blocks[args.blocks + "belief"] = markdown_belief(tables["table1"], ratios)
        if args.beside is not None:
            other = json.loads(args.beside.read_text())
            here = args.out.resolve().name
            blocks[args.blocks + "beside"] = markdown_beside(found, other, here, args.beside.resolve().parent.name)
        if not args.no_plots:
            from common.loading import load_config
            from distributed.plots import training_curves

            policies = [*trained_policies(specs[0]), *specs[0].curves]
            every = load_config(specs[0].config, []).training.probe_every_steps
            curves = training_curves(args.runs, policies, specs[0].seeds, args.out / "fig4.png", every)
            (args.out / "curves.json").write_text(json.dumps(curves, indent=1))
        if args.doc.is_file():
            fill_markers(args.doc, blocks)
    except (ConfigError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for f in found:
        print(f"{f['verdict']:>12s}  {f['claim']}: {f['ours'][0]:.3f} vs {f['ours'][1]:.3f}")
    print(
        json.dumps(
            {
                "tables": sorted(tables),
                "findings": {v: sum(f["verdict"] == v for f in found) for v in VERDICTS},
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
