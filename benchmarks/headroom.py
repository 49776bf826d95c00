"""Is there room for online learning? What search alone achieves, by search budget and traffic.

    python benchmarks/headroom.py [--config configs/experiments/results.yaml] [--episodes 30]
        [--iterations 5 20 100] [--q-checkpoint CKPT] [--num-actors 2]

Online learning can lift the full method only above where it starts: MCTS with the offline model
and an untrained, so almost uniform, root prior. This evaluates that start ("mcts-offline") on the
same `test` scenarios at several search budgets (planner.iterations; the prior first changes a
decision at the third iteration) and, at the largest budget, in three kinds of traffic of rising
aggression (the hidden intentions' politeness, time headway and desired speed, and the vehicle
density), with the IDM agent beside it. With `--q-checkpoint` (a run of `mcts-dqn-offline`), the
search with that learned Q prior is evaluated at each budget too. A success rate near 1 everywhere
means the curves of a learning run can rise only through exploration decay. One line per row; last
line: one JSON object.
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

from common.config import load_config  # noqa: E402
from distributed.evaluate import evaluate  # noqa: E402
from distributed.launch import offline_checkpoint  # noqa: E402
from learner.models.networks import InferenceSettings  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
OFFLINE = offline_checkpoint()
# scenario overrides; "default" is the suites' own traffic (common/config.py ScenarioConfig)
TRAFFIC: dict[str, list[str]] = {
    "default": [],
    "aggressive": [
        "scenario.politeness=[0.0,0.2]",
        "scenario.time_headway_s=[0.5,1.2]",
        "scenario.desired_speed_factor=[0.9,1.3]",
        "scenario.intersection_vehicles=20",
        "scenario.intersection_spawn_probability=0.9",
        "scenario.highway_vehicles=40",
    ],
    "harsher": [
        "scenario.politeness=[0.0,0.0]",
        "scenario.time_headway_s=[0.3,0.8]",
        "scenario.desired_speed_factor=[1.0,1.5]",
        "scenario.intersection_vehicles=30",
        "scenario.intersection_spawn_probability=1.0",
        "scenario.highway_vehicles=60",
    ],
}


def row(
    args: argparse.Namespace, policy: str, checkpoint: Path | None, iterations: int, traffic: str
) -> dict[str, Any]:
    cfg = load_config(args.config, [f"planner.iterations={iterations}", *TRAFFIC[traffic]])
    report = evaluate(cfg, policy, "test", args.episodes, False, None, checkpoint, args.num_actors)
    found = {
        "policy": policy,
        "iterations": iterations,
        "traffic": traffic,
        "success_rate": report["success_rate"],
        "episode_reward": report["episode_reward"],
        "minADE": report["minADE"],
        "failures": sorted({r["reason"] for r in report["scenarios"] if not r["success"]}),
    }
    ade = "" if found["minADE"] is None else f" minADE {found['minADE']:.2f}"
    print(
        f"{policy:17s} iterations {iterations:3d} traffic {traffic:10s}: success {found['success_rate']:.3f} "
        f"reward {found['episode_reward']:6.1f}{ade} failures {found['failures']}",
        flush=True,
    )
    return found


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--config", type=Path, default=ROOT / "configs" / "experiments" / "results.yaml")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--iterations", type=int, nargs="+", default=[5, 20, 100])
    p.add_argument("--q-checkpoint", type=Path, default=None, help="a mcts-dqn-offline run's checkpoint")
    p.add_argument("--num-actors", type=int, default=2, help="Ray actors (0: this process)")
    args = p.parse_args()
    InferenceSettings(threads=1).apply()
    if args.num_actors > 0:
        from distributed.cluster import connect

        connect(None, None)
    rows = []
    try:
        for it in args.iterations:
            rows.append(row(args, "mcts-offline", OFFLINE, it, "default"))
            if args.q_checkpoint is not None:
                rows.append(row(args, "mcts-dqn-offline", args.q_checkpoint, it, "default"))
        for traffic in TRAFFIC:
            if traffic != "default":
                rows.append(row(args, "mcts-offline", OFFLINE, max(args.iterations), traffic))
            rows.append(row(args, "idm", None, max(args.iterations), traffic))
    finally:
        if args.num_actors > 0:
            import ray

            ray.shutdown()
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
