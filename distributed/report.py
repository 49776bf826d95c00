"""An evaluation's report: its episodes' task metrics, failures by class, prediction metrics and
reaction latency pooled and per template, and the report files (report.json, report.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from actors.episode import EpisodeResult
from actors.failures import CLASSES
from actors.failures import count as count_failures
from actors.manoeuvres import REACTION_KEYS, latency_summary
from learner.metrics import PREDICTION_KEYS, prediction_metrics, task_metrics


def summary(results: list[EpisodeResult], reported: str | None, replay: bool, compared: bool) -> dict[str, Any]:
    """The report's figures over `results`: with predictions (`reported` names the predictor), and,
    `compared`, the compared offline model's on the same steps (keys `offline_*`); in `replay`
    traffic also the error over the agents the ego never influenced."""
    report: dict[str, Any] = {}
    report.update(task_metrics(results))
    report["failures"] = failure_counts(results)
    report["failures_by_template"] = {
        name: failure_counts([r for r in results if r.template == name])
        for name in sorted({r.template for r in results})
    }
    report.update({k: None for k in (*PREDICTION_KEYS, *REACTION_KEYS)})
    if reported is not None:
        report["predictor"] = reported
        report.update(pooled(results, offline=False))
        # the log is exact only for agents the ego has not influenced: the error over those alone
        # (in reactive traffic every agent perceives the ego, so there are none)
        report["minADE_uninfluenced"] = None
        if replay:
            pairs = [(r.predictions, without(r.hindsight, r.influenced)) for r in results if r.hindsight is not None]
            alone = prediction_metrics(pairs)["minADE"]
            report["minADE_uninfluenced"] = None if np.isnan(alone) else alone
    if compared:
        report.update(pooled(results, offline=True))
    if reported is not None:
        report["prediction_by_template"] = by_template(results)
    return report


def failure_counts(results: list[EpisodeResult]) -> dict[str, int]:
    """Failed episodes by class (`actors.failures`)."""
    return count_failures([r.failure for r in results])


def pooled(results: list[EpisodeResult], offline: bool) -> dict[str, float | int | None]:
    """The prediction metrics and reaction latency (`actors.manoeuvres`) pooled over the episodes:
    the evaluated predictor's, or (`offline`, keys `offline_*`) the compared offline model's on the
    same steps; None where nothing was predicted."""
    prefix = "offline_" if offline else ""
    pairs = [
        (r.offline_predictions if offline else r.predictions, r.hindsight) for r in results if r.hindsight is not None
    ]
    found = prediction_metrics(pairs) if any(p for p, _ in pairs) else {}
    out = {prefix + k: (None if np.isnan(found.get(k, np.nan)) else found[k]) for k in PREDICTION_KEYS}
    latency = latency_summary([x for r in results for x in (r.offline_reactions if offline else r.reactions)])
    return out | {prefix + k: v for k, v in latency.items()}


def by_template(results: list[EpisodeResult]) -> dict[str, dict[str, float | int | None]]:
    """`pooled` over each scenario template's episodes, with the compared offline model's where
    there is one: where a belief's gap to the offline model comes from."""
    out: dict[str, dict[str, float | int | None]] = {}
    for name in sorted({r.template for r in results}):
        rs = [r for r in results if r.template == name]
        offline = pooled(rs, offline=True) if any(r.offline_predictions for r in rs) else {}
        out[name] = {"episodes": len(rs), **pooled(rs, offline=False), **offline}
    return out


def without(hindsight: dict[str, Any], ids: list[int]) -> dict[str, Any]:
    """Hindsight futures with the given agents' futures marked unknown."""
    drop = np.isin(hindsight["ids"], ids)
    return {**hindsight, "valid": hindsight["valid"] & ~drop[..., None]}


def write_report(report: dict[str, Any], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2))
    summary = [
        k for k in report if k not in ("scenarios", "prediction_by_template", "failures", "failures_by_template")
    ]
    lines = [f"# Evaluation: {report['policy']} on {report['suite']}", ""]
    if "warning" in report:
        lines += [f"**Warning: {report['warning']}.**", ""]
    lines += ["| metric | value |", "|---|---|"]
    lines += [f"| {k} | {_fmt(report[k])} |" for k in summary]
    by_class = report.get("failures_by_template") or {}
    classes = [c for c in CLASSES if any(c in row for row in by_class.values())]
    if classes:
        lines += ["", "## Failures by class", "", "| template | " + " | ".join(classes) + " |"]
        lines += ["|" + "---|" * (len(classes) + 1)]
        rows_by = [*by_class.items(), ("all", report["failures"])]
        lines += [f"| {name} | " + " | ".join(str(row.get(c, 0)) for c in classes) + " |" for name, row in rows_by]
    templates = report.get("prediction_by_template") or {}
    if templates:
        cols = list(next(iter(templates.values())))
        lines += ["", "## Predictions by template", "", "| template | " + " | ".join(cols) + " |"]
        lines += ["|" + "---|" * (len(cols) + 1)]
        lines += [f"| {name} | " + " | ".join(_fmt(row.get(c)) for c in cols) + " |" for name, row in templates.items()]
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
