"""A plain-Python implementation of the same MCTS (loops, scalars), as the vectorized planner's reference.

Same rollout model, costs, selection rule, evaluation and backup as `actors.planner`; only the
per-node work is written with Python loops over options, steps, agent-modes and circles.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from actors.geometry import ReferencePath
from actors.planner.costs import EGO_SIZE, Obstacles, circle_geometry
from actors.planner.macro_actions import OPTIONS
from actors.planner.mcts import EgoState
from common.config import PlannerConfig


def _step_state(path: ReferencePath, s0: float, l0: float, v0: float, a: float, v_l: float, tau: float):
    t_stop = v0 / -a if a < 0 else math.inf
    te = min(tau, t_stop)
    s = s0 + te * (v0 + 0.5 * a * te)
    v = max(0.0, v0 + a * te)
    acc = a if (v > 0.0 or a > 0.0) else 0.0
    l = l0 + v_l * tau
    i = int(np.searchsorted(path.s_points[1:-1], s, side="right"))
    dx, dy = path.seg_dir[i]
    off = s - path.s_points[i]
    x = path.points[i, 0] + dx * off - dy * l
    y = path.points[i, 1] + dy * off + dx * l
    heading = path.seg_heading[i] + math.atan2(v_l, max(v, 1.0))
    offroad = l < path.l_min[i] or l > path.l_max[i]
    return s, l, v, acc, x, y, heading, path.seg_curvature[i], path.speed_limits[i], offroad


def _reward(path, state, option, depth, cfg: PlannerConfig, dt: float, obs: Obstacles, options=OPTIONS):
    s0, l0, v0, acc0 = state
    a, v_l = options[option]
    ego_off, ego_r = circle_geometry(np.array(EGO_SIZE[0]), np.array(EGO_SIZE[1]))
    n = cfg.option_length
    sums = [0.0] * 6
    risk_sum, prev_acc, last = 0.0, acc0, None
    touched: set[int] = set()  # agent-modes in contact so far (absorbing contacts)
    for k in range(1, n + 1):
        s, l, v, acc, x, y, h, kappa, limit, offroad = _step_state(path, s0, l0, v0, a, v_l, k * dt)
        jerk = (acc - prev_acc) / dt
        prev_acc = acc
        for j, term in enumerate((acc, jerk, v * v * kappa, l, v - limit)):
            sums[j] += term * term
        sums[5] += float(offroad)
        step = depth * n + k - 1
        for q in range(len(obs.weight)):
            if q in touched:
                risk_sum += obs.weight[q]
                continue
            hit = False
            for ce in ego_off:
                ex, ey = x + math.cos(h) * ce, y + math.sin(h) * ce
                for c in range(3):
                    ox, oy = obs.centres[step, q, c]
                    if math.hypot(ex - ox, ey - oy) < ego_r + obs.radius[q]:
                        hit = True
            if hit:
                risk_sum += obs.weight[q]
                if cfg.collision_ends:
                    touched.add(q)
        last = (s, l, v, acc)
    w = (cfg.w_acceleration, cfg.w_jerk, cfg.w_lateral_acceleration, cfg.w_route, cfg.w_speed)
    cost = sum(wi * si / n for wi, si in zip(w, sums[:5], strict=True))
    cost += cfg.w_offroad * sums[5] / n + cfg.w_collision * risk_sum / n
    return -cost, last


def _value(node: dict[str, Any], cfg: PlannerConfig) -> float:
    """Q~: the immediate reward until visited, then the mean return (the paper) or the best one."""
    if node["n"] == 0:
        return node["r"]
    return node["q"] if cfg.full_horizon else node["w"] / node["n"]


def _continuation(path, state, level, depth_max, cfg, dt, obs, g) -> float:
    """Hold, or brake at -4 m/s^2, from `state` to the horizon: the better discounted return."""
    options = np.array([[0.0, 0.0], [-4.0, 0.0]])
    best = -math.inf
    for o in range(len(options)):
        total, scale, st = 0.0, 1.0, state
        for d in range(level, depth_max):
            r, st = _reward(path, st, o, d, cfg, dt, obs, options)
            total += scale * r
            scale *= g
        best = max(best, total)
    return best


def reference_plan(path: ReferencePath, ego: EgoState, obs: Obstacles, cfg: PlannerConfig, dt: float, prior=None):
    """Returns (chosen option, root visit counts)."""
    k_opts = len(OPTIONS)
    depth_max = cfg.horizon // cfg.option_length
    g = cfg.gamma ** (cfg.option_length * dt)
    prior = [1.0 / k_opts] * k_opts if prior is None else list(prior)
    uniform = [1.0 / k_opts] * k_opts
    nodes: list[dict[str, Any]] = [
        {"state": (ego.s, ego.l, ego.v, ego.acc), "r": 0.0, "n": 0, "w": 0.0, "kids": None, "d": 0}
    ]

    def expand(i):
        node = nodes[i]
        node["kids"] = []
        for o in range(k_opts):
            r, st = _reward(path, node["state"], o, node["d"], cfg, dt, obs)
            nodes.append({"state": st, "r": r, "n": 0, "w": 0.0, "kids": None, "d": node["d"] + 1})
            node["kids"].append(len(nodes) - 1)

    expand(0)
    for _ in range(cfg.iterations):
        node, trail = 0, [0]
        while True:
            if nodes[node]["kids"] is None:
                if nodes[node]["n"] == 0 or nodes[node]["d"] == depth_max:
                    break
                expand(node)
            kids = nodes[node]["kids"]
            p = prior if node == 0 else uniform
            best, best_score = -1, -math.inf
            for j, c in enumerate(kids):
                ch = nodes[c]
                q = _value(ch, cfg)
                score = q + p[j] * cfg.c_p * math.sqrt(2.0 * math.log(max(nodes[node]["n"], 1.0)) / (ch["n"] + 1.0))
                if score > best_score:
                    best, best_score = c, score
            node = best
            trail.append(node)
            if nodes[node]["n"] == 0:
                break
        if cfg.full_horizon:
            leaf = nodes[node]
            if leaf["n"] == 0:
                leaf["q"] = leaf["r"]
                if leaf["d"] < depth_max:
                    leaf["q"] += g * _continuation(path, leaf["state"], leaf["d"], depth_max, cfg, dt, obs, g)
            for j in range(len(trail) - 1, -1, -1):
                nodes[trail[j]]["n"] += 1
                if j < len(trail) - 1:
                    i = nodes[trail[j]]
                    i["q"] = max(i.get("q", -math.inf), i["r"] + g * nodes[trail[j + 1]]["q"])
            continue
        ret = nodes[node]["r"]
        for j in range(len(trail) - 1, -1, -1):
            nodes[trail[j]]["n"] += 1
            nodes[trail[j]]["w"] += ret
            if j:
                ret = nodes[trail[j - 1]]["r"] + g * ret
    kids = nodes[0]["kids"]
    visits = [nodes[c]["n"] for c in kids]
    values = [_value(nodes[c], cfg) for c in kids]
    best = max(range(k_opts), key=lambda j: (visits[j], values[j], -j))
    return best, np.array(visits, dtype=float)


def fanned_trajectories(
    start: np.ndarray, heading: np.ndarray, speed: np.ndarray, turn: np.ndarray, steps: int, dt: float
) -> np.ndarray:
    """(A, M, steps, 2) trajectories: agent a, mode m drives at speed[a, m] with turn rate turn[a, m]."""
    time = dt * np.arange(1, steps + 1)
    h = heading[:, None, None] + turn[..., None] * time
    step = speed[..., None] * dt
    return start[:, None, None, :] + np.cumsum(np.stack([np.cos(h), np.sin(h)], -1) * step[..., None], axis=2)
