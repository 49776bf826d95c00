"""Macro-action MCTS over predicted beliefs (paper Sec. III-C), with a pluggable root prior.

Selection: argmax_a Q~(s, a) + Pr(a) C_p sqrt(2 log N_p / (n_a + 1)). Expanding a node rolls out
all 11 options at once and scores them against every kept agent x mode x step in one numpy pass
(`costs.node_reward`), so every child has its immediate reward (its evaluation) from the start and
an unvisited child's Q~ is that reward. A leaf is expanded when selection reaches it a second time
(below depth T_d), and selection continues into one of its new children; the newly reached node's
return is its own reward. Backup discounts by gamma^(T_o dt) per level. The chosen option is the
root's most visited child (ties: higher mean return, then lower index).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from actors.geometry import ReferencePath
from actors.planner.costs import Obstacles, cost_weights, node_reward
from actors.planner.macro_actions import NUM_OPTIONS, OPTIONS, option_trajectory, rollout
from common.config import PlannerConfig

F = NDArray[np.float64]
EGO_SIZE = (5.0, 2.0)


def selection_score(q: F, prior_cp: F, parent_visits: int, inv_sqrt_child: F) -> F:
    """Paper Eq. (8): Q~(s, a) + Pr(a) C_p sqrt(2 log N_p / (n_a + 1)), for all siblings at once.

    `prior_cp` is Pr(a) C_p; `inv_sqrt_child` is 1 / sqrt(n_a + 1) (looked up, not computed)."""
    scale = math.sqrt(2.0 * math.log(max(parent_visits, 1)))
    return q + prior_cp * scale * inv_sqrt_child


def backed_up(reward: float, discount: float, ret: float) -> float:
    """The return one level up the trail: G = r + gamma^(T_o dt) G' (the objective of Eq. (6))."""
    return reward + discount * ret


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
        cp_root = prior * cfg.c_p
        cp_below = np.full(NUM_OPTIONS, cfg.c_p / NUM_OPTIONS)
        visits, q, inv_sqrt = self.visits, self.q, self._inv_sqrt
        self.n = 1
        self.state[0] = (ego.s, ego.l, ego.v, ego.acc)
        self.reward[0] = 0.0
        self.children[0] = -1
        self.visits[0] = 0
        self.value_sum[0] = 0
        self.node_depth[0] = 0
        deadline = None if cfg.time_budget_ms is None else time.perf_counter() + cfg.time_budget_ms / 1e3
        self._expand(0, path, obstacles)
        it = 0
        while it < cfg.iterations:
            if deadline is not None and it > 0 and time.perf_counter() > deadline:
                break
            it += 1
            node, trail = 0, [0]
            while True:
                if self.children[node] < 0:
                    # a leaf: expanded on its second visit (below the horizon), else evaluated
                    if visits[node] == 0 or self.node_depth[node] == self.depth:
                        break
                    self._expand(node, path, obstacles)
                first = self.children[node]
                kids = slice(first, first + NUM_OPTIONS)
                score = selection_score(
                    q[kids], cp_root if node == 0 else cp_below, visits[node], inv_sqrt[visits[kids]]
                )
                node = first + int(score.argmax())
                trail.append(node)
                if visits[node] == 0:
                    break
            ret = float(self.reward[node])
            # G_node = r_node + discount * G_next, accumulated from the leaf up (the root's reward is 0)
            for j in range(len(trail) - 1, -1, -1):
                i = trail[j]
                visits[i] += 1
                self.value_sum[i] += ret
                q[i] = self.value_sum[i] / visits[i]
                if j:
                    ret = backed_up(float(self.reward[trail[j - 1]]), self.discount, ret)
        return self._result(path, prior, it)

    def _expand(self, node: int, path: ReferencePath, obstacles: Obstacles) -> None:
        cfg = self.cfg
        k = NUM_OPTIONS
        first = self.n
        if first + k > len(self.reward):
            raise RuntimeError("tree capacity exceeded")
        s, l, v, a = self.state[node]
        seg = rollout(path, s, l, v, OPTIONS, cfg.option_length, self.dt)
        start = int(self.node_depth[node]) * cfg.option_length
        r = node_reward(seg, a, self.dt, start, obstacles, cfg, EGO_SIZE, self.weights)
        idx = slice(first, first + k)
        self.state[idx, 0], self.state[idx, 1], self.state[idx, 2], self.state[idx, 3] = seg.last()
        self.reward[idx] = r
        self.q[idx] = r
        self.visits[idx] = 0
        self.value_sum[idx] = 0
        self.children[idx] = -1
        self.node_depth[idx] = self.node_depth[node] + 1
        self.children[node] = first
        self.n += k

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
