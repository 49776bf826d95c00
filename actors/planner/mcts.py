"""Macro-action MCTS over predicted beliefs (paper Sec. III-C), with a pluggable root prior.

Selection: argmax_a Q~(s, a) + Pr(a) C_p sqrt(2 log N_p / (n_a + 1)). Expanding a node rolls out
all 11 options at once and scores them against every kept agent x mode x step in one pass
(`kernels.node_rewards`), so every child has its immediate reward (its evaluation) from the start
and an unvisited child's Q~ is that reward. A leaf is expanded when selection reaches it a second time
(below depth T_d), and selection continues into one of its new children; the newly reached node's
return is its own reward. Backup discounts by gamma^(T_o dt) per level. The chosen option is the
root's most visited child (ties: higher mean return, then lower index).

The search loop runs compiled (`kernels.search`) on the tree's node arrays, which this class owns
and reads back; `tests/planner_reference.py` is the same search in plain Python.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from actors.geometry import ReferencePath
from actors.planner.costs import EGO_SIZE, Obstacles, cost_weights, ego_circles
from actors.planner.kernels import expand, search
from actors.planner.macro_actions import NUM_OPTIONS, OPTIONS, option_trajectory
from common.config import PlannerConfig

F = NDArray[np.float64]


@dataclass
class EgoState:
    s: float
    l: float
    v: float
    acc: float


@dataclass
class PlanResult:
    option: int
    """Index into OPTIONS of the chosen first macro-action."""
    sequence: list[int]
    """Most visited option at each depth, root first."""
    visits: F
    """Root children's visit counts (11,)."""
    values: F
    """Root children's mean returns (11,); immediate reward where unvisited."""
    prior: F
    iterations: int
    ego_plan: F
    """(T_o, 3) x, y, heading of the chosen option's rollout, world frame."""


class MCTS:
    def __init__(self, cfg: PlannerConfig, dt: float) -> None:
        if cfg.horizon % cfg.option_length:
            raise ValueError("planner.horizon must be a multiple of planner.option_length")
        self.cfg, self.dt = cfg, dt
        self.depth = cfg.horizon // cfg.option_length
        self.discount = cfg.gamma ** (cfg.option_length * dt)
        self.weights = cost_weights(cfg)
        cap = 1 + (cfg.iterations + 1) * NUM_OPTIONS
        self._alloc(cap)
        # 1 / sqrt(n + 1) by visit count, so selection gathers instead of dividing
        self._inv_sqrt = 1.0 / np.sqrt(np.arange(cfg.iterations + 2, dtype=np.float64) + 1.0)

    def _alloc(self, cap: int) -> None:
        self.state = np.zeros((cap, 4))  # s, l, v, acc at the end of the node's option
        self.reward = np.zeros(cap)
        self.visits = np.zeros(cap, dtype=np.int64)
        self.value_sum = np.zeros(cap)
        self.q = np.zeros(cap)  # mean return; the immediate reward until first visited
        self.children = np.full(cap, -1, dtype=np.int64)  # first child index; siblings contiguous
        self.node_depth = np.zeros(cap, dtype=np.int64)

    def plan(self, path: ReferencePath, ego: EgoState, obstacles: Obstacles, root_prior: F | None = None) -> PlanResult:
        cfg = self.cfg
        prior = np.full(NUM_OPTIONS, 1.0 / NUM_OPTIONS) if root_prior is None else np.asarray(root_prior, float)
        cp_root = np.ascontiguousarray(prior * cfg.c_p)
        cp_below = np.full(NUM_OPTIONS, cfg.c_p / NUM_OPTIONS)
        self.state[0] = (ego.s, ego.l, ego.v, ego.acc)
        self.reward[0] = 0.0
        self.children[0] = -1
        self.visits[0] = 0
        self.value_sum[0] = 0
        self.node_depth[0] = 0
        tree = (self.state, self.reward, self.visits, self.value_sum, self.q, self.children, self.node_depth)
        geometry = (path.table, path.interior)
        expansion = (
            geometry,
            OPTIONS,
            cfg.option_length,
            self.dt,
            obstacles.arrays(),
            (*ego_circles(EGO_SIZE), cfg.collision_ends),
            self.weights,
        )
        self.n = expand(tree, 1, 0, expansion)
        search_args = (expansion, self.depth, self.discount, cp_root, cp_below, self._inv_sqrt, cfg.full_horizon)
        if cfg.time_budget_ms is None:
            self.n = search(tree, self.n, cfg.iterations, *search_args)
            return self._result(path, prior, cfg.iterations)
        deadline = time.perf_counter() + cfg.time_budget_ms / 1e3
        it = 0
        while it < cfg.iterations and (it == 0 or time.perf_counter() <= deadline):
            self.n = search(tree, self.n, 1, *search_args)
            it += 1
        return self._result(path, prior, it)

    def _result(self, path: ReferencePath, prior: F, iterations: int) -> PlanResult:
        first = self.children[0]
        kids = slice(first, first + NUM_OPTIONS)
        visits = self.visits[kids].astype(np.float64)
        values = self.q[kids].copy()
        # most visits, then higher mean return, then the lower option index
        best = int(np.lexsort((-np.arange(NUM_OPTIONS), values, visits))[-1])
        sequence, node = [best], first + best
        while self.children[node] >= 0:
            c = self.children[node]
            v = self.visits[c : c + NUM_OPTIONS]
            if v.max() == 0:
                break
            j = int(np.argmax(v))
            sequence.append(j)
            node = c + j
        s, l, v0, _ = self.state[0]
        plan = option_trajectory(path, float(s), float(l), float(v0), best, self.cfg.option_length, self.dt)
        return PlanResult(best, sequence, visits, values, prior, iterations, plan)
