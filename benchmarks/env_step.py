"""Step cost per template: raw highway-env vs our env (observation included), and the observation alone.

    python benchmarks/env_step.py [--config configs/default.yaml] [--steps 300]

Raw highway-env: the same environment id and vehicle counts, stepping its own ego with IDLE and
computing its own (Kinematics) observation. Ours: DrivingEnv.step with the IDM baseline's actions
(policy time excluded), as the median step and the mean one: a `RegulatedRoad` tests right of way
on every fifth step only, which the median does not see and a run's throughput does. Last line: one
JSON object.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np

from actors.env import DrivingEnv
from actors.policies import IDMPolicy
from actors.scenarios import TEMPLATES, Scenario, load_suite
from common.loading import load_config


def raw_ms(env_id: str, env_cfg: dict[str, object], steps: int) -> float:
    cfg = {k: v for k, v in env_cfg.items() if k not in ("other_vehicles_type", "observation")}
    env = gym.make(env_id, config=cfg)
    env.reset(seed=0)
    times = []
    for i in range(steps):
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(1)
        times.append(time.perf_counter() - t0)
        if term or trunc:
            env.reset(seed=i + 1)
    return float(np.median(times) * 1e3)


def ours_ms(env: DrivingEnv, template: str, steps: int) -> tuple[float, float, float]:
    suite = load_suite("test")
    seeds = [suite.candidate(k).seed for k in range(400) if suite.candidate(k).template == template]
    policy = IDMPolicy()
    step_t: list[float] = []
    obs_t: list[float] = []
    k = 0
    obs, info = env.reset(options={"scenario": Scenario(template, seeds[k])})
    while len(step_t) < steps:
        action = policy.select_action(obs, info)
        t0 = time.perf_counter()
        obs, _, term, trunc, info = env.step(action)
        step_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        env.builder.build()
        obs_t.append(time.perf_counter() - t0)
        if term or trunc:
            k += 1
            obs, info = env.reset(options={"scenario": Scenario(template, seeds[k])})
    return float(np.median(step_t) * 1e3), float(np.mean(step_t) * 1e3), float(np.median(obs_t) * 1e3)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--config", type=Path, default=Path("configs/default.yaml"))
    p.add_argument("--steps", type=int, default=300)
    args = p.parse_args()
    cfg = load_config(args.config)
    env = DrivingEnv(cfg, "test")
    result: dict[str, dict[str, float]] = {}
    for name, template in TEMPLATES.items():
        raw = raw_ms(template.env_id, template.env_config(cfg.scenario), args.steps)
        step, mean, obs = ours_ms(env, name, args.steps)
        result[name] = {"raw_step_ms": raw, "env_step_ms": step, "env_step_mean_ms": mean, "observation_ms": obs}
        print(
            f"{name:13s} raw highway-env {raw:6.2f} ms | our env step {step:6.2f} ms (mean {mean:6.2f}) "
            f"| observation {obs:5.2f} ms"
        )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
