"""Prediction latency per decision at batch 1 on one thread: encoder + belief update + decoder.

    python benchmarks/model.py [--config configs/paper.yaml] [--set model.predictor=mtr] [--decisions 200]
                               [--inputs full|recorded]

Uses the paper's sizes by default (D = 256, 3 layers, 16 agents x 20 steps, 50 polylines x 20
points, M = 6, T_f = 80, N = 8 tracked agents) in `torch.inference_mode`. Each decision encodes one
observation, updates the 8 tracked beliefs with the ego plan, and decodes them plus the ego token.
Every part runs on `model.inference` as the actors' do (ONNX Runtime by default; `--set
model.inference=torch` for eager torch).
`--inputs full` (default): random observations with every token valid, the worst case.
`--inputs recorded`: observations recorded from the first 6 `test` scenarios driven by IDM (every
10th step), as an actor sees them: a few agents present, some polylines padding.
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from actors.env import DrivingEnv
from actors.episode import play
from actors.expert import admitted_scenarios
from actors.policies import make_policy
from actors.scenarios import load_suite
from common.config import Config
from common.loading import load_config
from learner.models.networks import InferenceSettings, Networks, obs_to_batch, relative_poses_torch


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--config", type=Path, default=Path("configs/paper.yaml"))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    p.add_argument("--decisions", type=int, default=200)
    p.add_argument("--inputs", choices=("full", "recorded"), default="full")
    args = p.parse_args()
    cfg = load_config(args.config, args.set)
    InferenceSettings(threads=1).apply()
    net = Networks(cfg).eval()
    o, m = cfg.observation, cfg.model
    g = torch.Generator().manual_seed(0)
    batches = random_batches(cfg, g) if args.inputs == "full" else recorded_batches(cfg)
    tracked = torch.arange(1, o.num_tracked + 1)
    belief = torch.randn(o.num_tracked, m.hidden_dim, generator=g)
    plan = torch.randn(o.num_tracked, m.ego_plan_steps, 3, generator=g)
    parts: dict[str, list[float]] = {"encoder": [], "belief": [], "decoder": [], "total": []}
    with torch.inference_mode():
        for i in range(args.decisions + 10):
            batch = batches[i % len(batches)]
            t0 = time.perf_counter()
            ctx = net.context(batch)  # the encoder, plus what the attention decoders read
            z = ctx.z
            t1 = time.perf_counter()
            b, _ = net.belief_cell(net.belief_input(z[0, tracked], plan), belief)
            t2 = time.perf_counter()
            anchor = net.anchors(batch)[0]
            pred = net.decode(b[None], anchor[tracked][None], ctx, tracked[None])
            # the lane refinement and map prior, if on; the refinement reads the beliefs, as the actors'
            net.with_map(pred, b[None], batch, tracked)
            net.decode_ego(z[0, 0], anchor[0])
            net.q.q1(z[0, 0])
            t3 = time.perf_counter()
            if i >= 10:  # warm-up excluded
                for name, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t3 - t0), strict=True):
                    parts[name].append(dt * 1e3)
    for k, v in parts.items():
        print(f"{k:8s} median {np.median(v):6.2f} ms  p95 {np.percentile(v, 95):6.2f} ms")
    total = parts["total"]
    params = sum(p.numel() for p in net.parameters())
    report = {"median_ms": float(np.median(total)), "p95_ms": float(np.percentile(total, 95)), "parameters": params}
    print(json.dumps({**report, "inputs": args.inputs, "observations": len(batches)}))


def random_batches(cfg: Config, g: torch.Generator) -> list[dict[str, torch.Tensor]]:
    o = cfg.observation
    batch = {
        "agents": torch.randn(1, o.num_agents, o.history_steps, 8, generator=g),
        "agents_mask": torch.ones(1, o.num_agents, o.history_steps, dtype=torch.bool),
        "polylines": torch.randn(1, o.num_polylines, o.waypoints, 6, generator=g),
        "polylines_mask": torch.ones(1, o.num_polylines, o.waypoints, dtype=torch.bool),
        "rel_pose": relative_poses_torch(torch.randn(1, o.num_agents + o.num_polylines, 3, generator=g) * 20),
    }
    return [batch]


def recorded_batches(cfg: Config, scenarios: int = 6, every: int = 10) -> list[dict[str, torch.Tensor]]:
    suite = load_suite("test")
    env = DrivingEnv(cfg, suite)
    policy = make_policy("idm", cfg)
    out = []
    for scenario in admitted_scenarios(suite, scenarios, env.experts):
        out += [obs_to_batch([r.obs]) for i, r in enumerate(play(env, policy, scenario)) if i % every == 0]
    return out


if __name__ == "__main__":
    main()
