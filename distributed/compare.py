"""Two evaluation reports paired on their common scenarios: what one adds or removes, by failure class.

    python -m distributed.compare BASE/report.json OTHER/report.json [--first N] [--out DIR]

Success and reward on the same scenarios, their paired differences (OTHER - BASE) with standard
errors, the scenarios OTHER wins and loses and, for each template, the failure classes of both
(`actors.failures`) on the scenarios where they differ. `--first N` pairs only the first N common
scenarios in BASE's order (a 100-scenario series checkpoint against a 50-scenario acceptance set).
Writes DIR/compare.json and DIR/compare.md with --out; prints the markdown.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np


def paired(base: dict[str, Any], other: dict[str, Any], first: int | None = None) -> dict[str, Any]:
    """The paired comparison of two reports' rows on the scenarios both played (the first `first`
    of them in `base`'s order)."""
    if first is not None and first < 1:
        raise ValueError(f"first is at least 1, got {first}")
    a = {r["scenario"]: r for r in base["scenarios"]}
    b = {r["scenario"]: r for r in other["scenarios"]}
    common = [s for s in a if s in b][:first]
    if not common:
        raise ValueError("the two reports share no scenario")
    out: dict[str, Any] = {"base": base["policy"], "other": other["policy"], "scenarios": len(common)}
    for key in ("success", "reward"):
        x = np.array([float(a[s][key]) for s in common])
        y = np.array([float(b[s][key]) for s in common])
        d = y - x
        se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
        out[key] = {"base": float(x.mean()), "other": float(y.mean()), "difference": float(d.mean()), "se": se}
    won = [s for s in common if b[s]["success"] and not a[s]["success"]]
    lost = [s for s in common if a[s]["success"] and not b[s]["success"]]
    out["won"] = [{"scenario": s, "base_failure": a[s]["failure"]} for s in won]
    out["lost"] = [{"scenario": s, "other_failure": b[s]["failure"]} for s in lost]
    by_template: dict[str, dict[str, dict[str, int]]] = {}
    for name in sorted({a[s]["template"] for s in common}):
        rows = [s for s in common if a[s]["template"] == name]
        by_template[name] = {
            "base": dict(Counter(a[s]["failure"] for s in rows if not a[s]["success"])),
            "other": dict(Counter(b[s]["failure"] for s in rows if not b[s]["success"])),
        }
    out["failures_by_template"] = by_template
    return out


def markdown(c: dict[str, Any]) -> str:
    lines = [f"# {c['other']} against {c['base']}, paired on {c['scenarios']} scenarios", ""]
    lines += ["| | base | other | other - base (s.e.) |", "|---|---|---|---|"]
    for key in ("success", "reward"):
        v = c[key]
        lines.append(f"| {key} | {v['base']:.3f} | {v['other']:.3f} | {v['difference']:+.3f} ({v['se']:.3f}) |")
    lines += [
        "",
        f"Won ({len(c['won'])}): " + ", ".join(f"{w['scenario']} (was {w['base_failure']})" for w in c["won"]),
    ]
    lines += [f"Lost ({len(c['lost'])}): " + ", ".join(f"{w['scenario']} ({w['other_failure']})" for w in c["lost"])]
    lines += ["", "| template | base failures | other failures |", "|---|---|---|"]
    for name, f in c["failures_by_template"].items():
        show = [", ".join(f"{k} {n}" for k, n in sorted(f[side].items())) or "—" for side in ("base", "other")]
        lines.append(f"| {name} | {show[0]} | {show[1]} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m distributed.compare", description=__doc__)
    p.add_argument("base", type=Path, help="the report compared against (report.json)")
    p.add_argument("other", type=Path, help="the report compared (report.json)")
    p.add_argument("--first", type=int, default=None, help="pair only the first N common scenarios")
    p.add_argument("--out", type=Path, default=None, help="write compare.json and compare.md here")
    args = p.parse_args(argv)
    try:
        reports = [json.loads(path.read_text()) for path in (args.base, args.other)]
        c = paired(reports[0], reports[1], first=args.first)
    except (OSError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    text = markdown(c)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "compare.json").write_text(json.dumps(c, indent=2))
        (args.out / "compare.md").write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
