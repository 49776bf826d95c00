"""Does prediction decide outcomes here? Search with each predictor, in each traffic mode, by budget.

    python benchmarks/headroom.py [--config configs/experiments/results.yaml] [--episodes 50]
        [--traffic replay reactive] [--iterations 5 20 100] [--num-actors 2]
        [--out docs/results/headroom.json] [--doc docs/RESULTS.md]

On the first `--episodes` admitted `test` scenarios of each traffic mode: the IDM agent, and MCTS
with a uniform root prior planning on constant-velocity predictions (`cv`), the scenario's exact
log (`log`, privileged) and the shipped offline model, at each search budget (planner.iterations).
Where the log wins clearly over constant velocity, a better belief has room to win. Rows are
written to `--out` as they finish and a re-run skips the rows it already has (for the same config,
episodes and offline model), so the benchmark resumes; the table in `--doc` between the
`<!-- headroom -->` markers is regenerated from that file. One line per row; last line: one JSON
object (all rows).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from actors.failures import CLASSES  # noqa: E402
from common.files import sha256  # noqa: E402
from common.loading import load_config  # noqa: E402
from distributed.evaluate import evaluate  # noqa: E402
from distributed.launch import offline_checkpoint  # noqa: E402
from distributed.results import fill_markers  # noqa: E402
from learner.checkpoint import run_config  # noqa: E402
from learner.models.networks import InferenceSettings  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PREDICTORS = ("cv", "log", "checkpoint")
LABELS = {
    "idm": "IDM agent",
    "cv": "MCTS + constant velocity",
    "log": "MCTS + exact log",
    "checkpoint": "MCTS + offline model",
}


def key(traffic: str, policy: str, iterations: int | None) -> str:
    return f"{traffic}/{policy}/{iterations if iterations is not None else '-'}"


def run_row(args: argparse.Namespace, traffic: str, predictor: str | None, iterations: int | None) -> dict[str, Any]:
    overrides = [f"scenario.traffic={traffic}", "planner.prior=uniform"]
    if iterations is not None:
        overrides.append(f"planner.iterations={iterations}")
    checkpoint = args.checkpoint if predictor == "checkpoint" else None
    cfg = run_config(args.config, overrides, checkpoint)  # the checkpoint's model keys, as in distributed.evaluate
    policy = "idm" if predictor is None else "mcts"
    report = evaluate(cfg, policy, "test", args.episodes, False, predictor, checkpoint, args.num_actors)
    return {
        "traffic": traffic,
        "policy": predictor or "idm",
        "iterations": iterations,
        "episodes": report["episodes"],
        "success_rate": report["success_rate"],
        "episode_reward": report["episode_reward"],
        "minADE": report["minADE"],
        "minADE_uninfluenced": report.get("minADE_uninfluenced"),
        "failures": report["failures"],
        "decision_ms_median": report["decision_ms_median"],
    }


def markdown(rows: list[dict[str, Any]], traffics: list[str], iterations: list[int]) -> str:
    by = {key(r["traffic"], r["policy"], r["iterations"]): r for r in rows}
    head = "| policy | iterations | " + " | ".join(f"{t}: success / reward / minADE" for t in traffics) + " |"
    lines = [head, "|---|---|" + "---|" * len(traffics)]
    plan: list[tuple[str, int | None]] = [("idm", None)] + [(p, i) for p in PREDICTORS for i in iterations]
    for policy, it in plan:
        cells = []
        for t in traffics:
            r = by.get(key(t, policy, it))
            if r is None:
                cells.append("not run")
                continue
            ade = "–" if r["minADE"] is None else f"{r['minADE']:.2f} m"
            if policy == "log" and r["minADE_uninfluenced"] is not None:
                ade += f" ({r['minADE_uninfluenced']:.2f} m uninfluenced)"
            cells.append(f"{r['success_rate']:.2f} / {r['episode_reward']:.1f} / {ade}")
        lines.append(f"| {LABELS[policy]} | {it if it is not None else '–'} | " + " | ".join(cells) + " |")
    n = sorted({r["episodes"] for r in rows})
    lines += [
        "",
        f"First {', '.join(map(str, n))} admitted `test` scenarios of each mode; uniform root prior. The exact log "
        "is exact for every agent the ego did not influence; one that left its log gets two guesses at 0.5, its "
        "logged path from the nearest logged point and its current state at constant velocity.",
    ]
    for t in traffics:
        measured = [(p, i, by[key(t, p, i)]) for p, i in plan if key(t, p, i) in by]
        classes = [c for c in CLASSES if any(c in r.get("failures", {}) for _, _, r in measured)]
        if not classes:
            continue
        lines += ["", f"Failures by class, {t} (`actors/failures.py`):", ""]
        lines += ["| policy | iterations | " + " | ".join(classes) + " |", "|---|---|" + "---|" * len(classes)]
        for name, budget, r in measured:
            counts = r.get("failures", {})
            counted = " | ".join(str(counts.get(c, 0)) for c in classes)
            lines.append(f"| {LABELS[name]} | {budget if budget is not None else '–'} | {counted} |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--config", type=Path, default=ROOT / "configs" / "experiments" / "results.yaml")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--traffic", nargs="+", default=["replay", "reactive"], choices=["replay", "reactive"])
    p.add_argument("--iterations", type=int, nargs="+", default=[5, 20, 100])
    p.add_argument("--predictors", nargs="+", default=["idm", *PREDICTORS], choices=["idm", *PREDICTORS])
    p.add_argument("--checkpoint", type=Path, default=offline_checkpoint(), help="the offline model")
    p.add_argument("--num-actors", type=int, default=2, help="Ray actors (0: this process)")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "headroom.json")
    p.add_argument("--doc", type=Path, default=ROOT / "docs" / "RESULTS.md")
    args = p.parse_args()
    InferenceSettings(threads=1).apply()
    # a row is reused only if it was measured under the same config and episodes (and, for the
    # offline model's rows, the same model)
    stamp = {"config": load_config(args.config).digest(), "episodes": args.episodes}
    model_stamp = {**stamp, "offline_model": sha256(args.checkpoint)[:16]}
    old = json.loads(args.out.read_text()) if args.out.is_file() else {}
    rows: list[dict[str, Any]] = [
        r for r in old.get("rows", []) if r.get("stamp") == (model_stamp if r["policy"] == "checkpoint" else stamp)
    ]
    done = {key(r["traffic"], r["policy"], r["iterations"]) for r in rows}
    if args.num_actors > 0:
        from distributed.cluster import connect

        connect(None, None)
    try:
        for traffic in args.traffic:
            plan: list[tuple[str | None, int | None]] = [(None, None)] if "idm" in args.predictors else []
            plan += [(q, i) for q in PREDICTORS if q in args.predictors for i in args.iterations]
            for predictor, it in plan:
                if key(traffic, predictor or "idm", it) in done:
                    continue
                found = run_row(args, traffic, predictor, it)
                found["stamp"] = model_stamp if predictor == "checkpoint" else stamp
                rows.append(found)
                args.out.parent.mkdir(parents=True, exist_ok=True)
                args.out.write_text(json.dumps({"rows": rows}, indent=1))
                print(json.dumps(found), flush=True)
    finally:
        if args.num_actors > 0:
            import ray

            ray.shutdown()
    if args.doc.is_file():
        fill_markers(args.doc, {"headroom": markdown(rows, ["replay", "reactive"], args.iterations)})
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
