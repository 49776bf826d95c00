"""Decision latency of the macro-action MCTS, on one core.

    python benchmarks/planner.py [--scenes 20] [--repeats 5] [--reference-scenes 3]

The paper configuration: 100 iterations, 11 options, T_o = 20, depth 4, 8 agents x 6 modes x 80
steps, p_th = 0.15, on random scenes around a curved route (agents within 50 m, six fanned modes,
Dirichlet mode probabilities). Also option lengths 1, 5, 10, 40 at the same horizon, and the
plain-Python reference implementation of the same search (tests/planner_reference.py) on a few
scenes. Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from actors.geometry import ReferencePath  # noqa: E402
from actors.planner.costs import prepare_obstacles  # noqa: E402
from actors.planner.mcts import MCTS, EgoState  # noqa: E402
from common.config import PlannerConfig  # noqa: E402
from tests.planner_reference import fanned_trajectories, reference_plan  # noqa: E402

DT = 0.1
PAPER = PlannerConfig(option_length=20, horizon=80, iterations=100, p_threshold=0.15, prior="uniform")


def curved_path() -> ReferencePath:
    # 60 m straight, a 20 m-radius left turn, 100 m straight: an intersection-like route
    straight = np.c_[np.linspace(-60, 0, 2), np.zeros(2)]
    arc_t = np.linspace(0, np.pi / 2, 64)
    arc = np.c_[20 * np.sin(arc_t), 20 - 20 * np.cos(arc_t)]
    exit_ = np.c_[np.full(2, 20.0), np.linspace(20, 120, 2)]
    pts = np.vstack([straight, arc[1:], exit_[1:]])
    return ReferencePath(pts, np.full(len(pts), 12.0), np.tile([-2.0, 2.0], (len(pts), 1)))


def scene(seed: int, agents: int = 8, modes: int = 6, t: int = 80) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    r = rng.uniform(5, 50, agents)
    phi = rng.uniform(-np.pi, np.pi, agents)
    start = np.c_[r * np.cos(phi), r * np.sin(phi)]
    heading = rng.uniform(-np.pi, np.pi, agents)
    speed = rng.uniform(0, 10, (agents, modes))
    turn = np.linspace(-0.4, 0.4, modes)[None, :] + rng.normal(0, 0.05, (agents, modes))
    traj = fanned_trajectories(start, heading, speed, turn, t, DT)
    probs = rng.dirichlet(np.ones(modes), size=agents)
    return traj, probs, np.tile([5.0, 2.0], (agents, 1)), heading


def timed(cfg: PlannerConfig, scenes: int, repeats: int) -> list[float]:
    path, planner, out = curved_path(), MCTS(cfg, DT), []
    for seed in range(scenes):
        traj, probs, sizes, heading = scene(seed)
        ego = EgoState(60.0, 0.0, 8.0, 0.0)
        ego_xy = path.position(ego.s, ego.l)
        for _ in range(repeats):
            t0 = time.perf_counter()
            obstacles = prepare_obstacles(traj, probs, sizes, cfg, ego_xy, 120.0, heading)
            planner.plan(path, ego, obstacles)
            out.append((time.perf_counter() - t0) * 1e3)
    return out


def reference_times(cfg: PlannerConfig, scenes: int) -> list[float]:
    path, out = curved_path(), []
    for seed in range(scenes):
        traj, probs, sizes, heading = scene(seed)
        ego = EgoState(60.0, 0.0, 8.0, 0.0)
        t0 = time.perf_counter()
        obstacles = prepare_obstacles(traj, probs, sizes, cfg, path.position(ego.s, ego.l), 120.0, heading)
        reference_plan(path, ego, obstacles, cfg, DT)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--reference-scenes", type=int, default=3)
    args = p.parse_args()
    paper = timed(PAPER, args.scenes, args.repeats)
    med, p95 = float(np.median(paper)), float(np.percentile(paper, 95))
    print(f"paper configuration (T_o=20, depth 4, 100 iterations): median {med:.2f} ms, p95 {p95:.2f} ms")
    by_length = {}
    for length in (1, 5, 10, 20, 40):
        ms = (
            paper
            if length == 20
            else timed(dataclasses.replace(PAPER, option_length=length), args.scenes, args.repeats)
        )
        by_length[str(length)] = float(np.median(ms))
        print(f"option length {length:2d} (depth {80 // length:2d}): median {by_length[str(length)]:.2f} ms")
    ref = reference_times(PAPER, args.reference_scenes)
    ref_med = float(np.median(ref))
    print(f"plain-Python reference, paper configuration: median {ref_med:.1f} ms ({ref_med / med:.0f}x slower)")
    print(json.dumps({"median_ms": med, "p95_ms": p95, "reference_median_ms": ref_med, "by_length": by_length}))


if __name__ == "__main__":
    main()
