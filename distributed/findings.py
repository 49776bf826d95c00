"""The paper's claims tested on the tables' numbers: each claim (`configs/experiments/findings.yaml`)
a difference between two rows with its standard error, and a verdict."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from common.config import ConfigError

FINDINGS_FILE = Path(__file__).resolve().parent.parent / "configs" / "experiments" / "findings.yaml"

EPISODE_FIELDS = {
    "success_rate": "success",
    "task_time": "steps",
    "log_divergence": "log_divergence",
    "episode_reward": "reward",
}
"""Report metrics that are means of a per-episode field (`scenarios` rows), and that field."""


@dataclass(frozen=True)
class Finding:
    claim: str
    table: str
    better: str
    worse: str
    metric: str
    higher_is_better: bool = True
    alike: bool = False
    """The claim is that the two rows perform alike: it holds when they differ by no more than
    2 s.e. (which only says no difference was detected at this sample size)."""
    against: str | None = None
    """Compare `metric` with this metric of the same evaluations instead of another row's
    (`better` and `worse` name one row): its offline model on the same steps."""


def load_findings(path: Path = FINDINGS_FILE) -> list[Finding]:
    """The claims of a findings file; an entry with an unknown or missing key is an error naming it."""
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict) or set(data) != {"findings"} or not isinstance(data["findings"], list):
        raise ConfigError(f"{path}: a findings file is a mapping with one key, 'findings', a list of claims")
    known = {f.name for f in fields(Finding)}
    out = []
    for i, item in enumerate(data["findings"]):
        if not isinstance(item, dict) or set(item) - known:
            extra = sorted(set(item) - known) if isinstance(item, dict) else item
            raise ConfigError(f"{path}: claim {i}: unknown keys {extra}; known: {sorted(known)}")
        try:
            out.append(Finding(**item))
        except TypeError as exc:
            raise ConfigError(f"{path}: claim {i} ({item.get('claim')!r}): {exc}") from None
    return out


def load_raw(results: Path, entry: dict[str, Any]) -> list[dict[str, Any]]:
    return [json.loads((results / name).read_text()) for name in entry["reports"]]


def same_steps_difference(reports: list[dict[str, Any]], metric: str, against: str) -> tuple[float, float, str]:
    """metric − against within each evaluation (two models measured on the same steps), and the
    standard error of its mean over the evaluations (seeds)."""
    d = np.array([r[metric] - r[against] for r in reports if r.get(metric) is not None and r.get(against) is not None])
    if not len(d):
        raise ValueError(f"{metric} and {against} are not both reported")
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0
    return float(d.mean()), se, f"paired within {len(d)} evaluations"


def paired_difference(a: list[dict[str, Any]], b: list[dict[str, Any]], metric: str) -> tuple[float, float, str]:
    """a − b and its standard error. Task metrics: per scenario (both rows play the same scenarios;
    each scenario's value averaged over a row's seeds), so scenario difficulty cancels. Prediction
    metrics exist per evaluation only: the difference of the seed means, with Welch's standard error."""
    if metric in EPISODE_FIELDS:
        field = EPISODE_FIELDS[metric]

        def per_scenario(reports: list[dict[str, Any]]) -> dict[str, float]:
            rows: dict[str, list[float]] = {}
            for r in reports:
                for s in r["scenarios"]:
                    rows.setdefault(s["scenario"], []).append(float(s[field]))
            return {k: float(np.mean(v)) for k, v in rows.items()}

        pa, pb = per_scenario(a), per_scenario(b)
        common = sorted(set(pa) & set(pb))
        d = np.array([pa[k] - pb[k] for k in common])
        return float(d.mean()), float(d.std(ddof=1) / np.sqrt(len(d))), f"paired over {len(d)} scenarios"
    va = np.array([r[metric] for r in a if r.get(metric) is not None], dtype=float)
    vb = np.array([r[metric] for r in b if r.get(metric) is not None], dtype=float)
    if not len(va) or not len(vb):
        raise ValueError(f"{metric} is not reported by both rows")

    def var_of_mean(v: np.ndarray) -> float:
        return float(v.var(ddof=1) / len(v)) if len(v) > 1 else 0.0

    se = float(np.sqrt(var_of_mean(va) + var_of_mean(vb)))
    return float(va.mean() - vb.mean()), se, f"seed means ({len(va)} vs {len(vb)} evaluations)"


VERDICTS = ("holds", "within noise", "reversed", "differs", "no spread")


def verdict(diff: float, se: float, higher_is_better: bool, alike: bool = False) -> str:
    """'holds' / 'reversed' when the difference exceeds two standard errors, else 'within noise';
    for a claim that two rows are alike, 'holds' within two standard errors, else 'differs'.
    'no spread' when a difference has no standard error to be judged by (one evaluation a side)."""
    signed = diff if higher_is_better else -diff
    if se == 0 and diff != 0:
        return "no spread"
    if abs(diff) <= 2 * se:
        return "holds" if alike else "within noise"
    if alike:
        return "differs"
    return "holds" if signed > 0 else "reversed"


def check_findings(tables: dict[str, dict[str, Any]], results: Path) -> list[dict[str, Any]]:
    """Each claim of `configs/experiments/findings.yaml` tested on the tables, or noted as not tested."""
    found = []
    for f in load_findings():
        t = tables.get(f.table, {})
        if f.better not in t or f.worse not in t:
            print(f"note: not tested (rows not in {f.table}): {f.claim}", file=sys.stderr)
            continue
        if f.against is not None:
            if t[f.better].get(f.against) is None:
                print(f"note: not tested ({f.against} not reported): {f.claim}", file=sys.stderr)
                continue
            diff, se, how = same_steps_difference(load_raw(results, t[f.better]), f.metric, f.against)
            ours = [t[f.better][f.metric], t[f.better][f.against]]
            paper_a, paper_b = t[f.better]["paper"].get(f.metric), None
        else:
            diff, se, how = paired_difference(load_raw(results, t[f.better]), load_raw(results, t[f.worse]), f.metric)
            ours = [t[f.better][f.metric], t[f.worse][f.metric]]
            paper_a, paper_b = t[f.better]["paper"].get(f.metric), t[f.worse]["paper"].get(f.metric)
        found.append(
            {
                "claim": f.claim,
                "metric": f.metric,
                "better": f.better,
                "worse": f.worse,
                "ours": ours,
                "difference": diff,
                "standard_error": se,
                "test": how,
                "verdict": verdict(diff, se, f.higher_is_better, f.alike),
                "paper": [paper_a, paper_b],
            }
        )
    return found
