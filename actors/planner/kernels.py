"""The planner's inner loops, compiled with numba: sibling rollouts, node costs, collision risk.

Why compiled: one expansion scores 11 options x 20 steps against ~20 kept agent-modes. In numpy
that is about 40 array operations of a few thousand elements each, so the per-call overhead of
each operation, not the arithmetic, was the cost of a plan (profile in the README). These loops do
the same arithmetic in one pass per expansion. `mcts.MCTS` runs `search`; `macro_actions.rollout`
(the ego's plan, the IL prior) and `costs.collision_risk` (Eq. 7 on a rollout) wrap the pieces for
Python callers; the plain-Python reference search in the tests checks the whole against an
independent implementation.

Path table columns (one row per reference-path segment, `ReferencePath.table`):
x, y, dir_x, dir_y, s_start, heading, curvature, speed_limit, l_min, l_max.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from common.jit import jit

F = NDArray[np.float64]
ROLLOUT_FIELDS = ("s", "l", "v", "acc", "x", "y", "heading", "curvature", "speed_limit", "offroad")
"""Rows of `rollout_states`' output, in order (offroad as 0.0 / 1.0)."""
COSTS = 5
"""Node cost terms: acceleration, jerk, lateral acceleration, route deviation, speed - limit."""


@jit
def rollout_states(table: F, interior: F, s0: F, l0: F, v0: F, options: F, steps: int, dt: float) -> F:
    """(10, K, T) states after each of `steps` steps of K options (K, 2) = (acceleration, lateral
    speed) from K start states: the closed form of `KinematicEgo.step` (braking stops at v = 0 and
    stays there), then the reference-path frame at (s, l). Rows: `ROLLOUT_FIELDS`."""
    k = options.shape[0]
    out = np.empty((10, k, steps))
    for i in range(k):
        a, v_l = options[i, 0], options[i, 1]
        # time to standstill: braking options stop, the others never do
        t_stop = v0[i] * (1.0 / -a) if a < 0.0 else 1e9
        for j in range(steps):
            tau = dt * (j + 1)
            te = min(tau, t_stop)
            s = s0[i] + te * (v0[i] + 0.5 * a * te)
            v = max(0.0, v0[i] + a * te)
            acc = a if (v > 0.0 or a > 0.0) else 0.0
            lat = l0[i] + v_l * tau
            row = np.searchsorted(interior, s, side="right")
            off = s - table[row, 4]
            out[0, i, j] = s
            out[1, i, j] = lat
            out[2, i, j] = v
            out[3, i, j] = acc
            out[4, i, j] = table[row, 0] + table[row, 2] * off - table[row, 3] * lat
            out[5, i, j] = table[row, 1] + table[row, 3] * off + table[row, 2] * lat
            out[6, i, j] = table[row, 5] + math.atan2(v_l, max(v, 1.0))
            out[7, i, j] = table[row, 6]
            out[8, i, j] = table[row, 7]
            out[9, i, j] = 1.0 if (lat < table[row, 8] or lat > table[row, 9]) else 0.0
    return out


@jit
def node_cost_terms(states: F, acc_before: F, dt: float) -> F:
    """(5, K) mean squares over the node's steps of acceleration, jerk (the first against
    `acc_before` (K,)), lateral acceleration v^2 kappa, route deviation l and speed - limit."""
    k, t = states.shape[1], states.shape[2]
    out = np.zeros((COSTS, k))
    for i in range(k):
        prev = acc_before[i]
        for j in range(t):
            acc, v = states[3, i, j], states[2, i, j]
            jerk = (acc - prev) / dt
            lat_acc = v * v * states[7, i, j]
            speed = v - states[8, i, j]
            out[0, i] += acc * acc
            out[1, i] += jerk * jerk
            out[2, i] += lat_acc * lat_acc
            out[3, i] += states[1, i, j] * states[1, i, j]
            out[4, i] += speed * speed
            prev = acc
    return out / t


@jit
def collision_risk_sum(
    states: F,
    start: int,
    centre_xy: F,
    centres: F,
    radius: F,
    weight: F,
    extent: F,
    ego_offsets: F,
    ego_radius: float,
    absorbing: bool,
) -> F:
    """Paper Eq. (7) for K rollouts (K,): sum over kept agent-modes q of weight_q times whether
    the ego's covering circles overlap q's at each step, averaged over the node's steps. With
    `absorbing`, a contact counts from its first step to the node's end. A pair whose centres are
    farther apart than the two vehicles' extents is skipped before any circle."""
    k, t = states.shape[1], states.shape[2]
    q_count = weight.shape[0]
    ego_reach = ego_offsets.max() + ego_radius
    risk = np.zeros(k)
    touched = np.zeros(q_count, dtype=np.bool_)
    for i in range(k):
        total = 0.0
        touched[:] = False
        for j in range(t):
            step = start + j
            x, y = states[4, i, j], states[5, i, j]
            c, s = math.cos(states[6, i, j]), math.sin(states[6, i, j])
            at_step = 0.0
            for q in range(q_count):
                if touched[q]:
                    at_step += weight[q]
                    continue
                dx, dy = x - centre_xy[step, q, 0], y - centre_xy[step, q, 1]
                reach = ego_reach + extent[q]
                if dx * dx + dy * dy >= reach * reach:
                    continue
                limit = ego_radius + radius[q]
                hit = False
                for e in range(ego_offsets.shape[0]):
                    ex, ey = x + c * ego_offsets[e], y + s * ego_offsets[e]
                    for o in range(centres.shape[2]):
                        gx, gy = ex - centres[step, q, o, 0], ey - centres[step, q, o, 1]
                        if gx * gx + gy * gy < limit * limit:
                            hit = True
                if hit:
                    at_step += weight[q]
                    touched[q] = absorbing
            total += at_step
        risk[i] = total / t
    return risk


@jit
def node_rewards(
    table: F,
    interior: F,
    starts: F,
    options: F,
    steps: int,
    dt: float,
    start: int,
    obstacles: tuple[F, F, F, F, F],
    ego: tuple[F, float, bool],
    weights: F,
) -> tuple[F, F]:
    """One node's term of the paper's Eq. (6), -sum_i w_i c_i(n), for K options, option k from
    start state `starts[k]` (s, l, v, acc), and the K children's end states (K, 4). `weights`:
    collision, off-road, then the 5 `node_cost_terms` weights. The discount is applied in the
    tree's backup."""
    k = options.shape[0]
    states = rollout_states(
        table, interior, starts[:, 0].copy(), starts[:, 1].copy(), starts[:, 2].copy(), options, steps, dt
    )
    costs = node_cost_terms(states, starts[:, 3].copy(), dt)
    centre_xy, centres, radius, weight, extent = obstacles
    risk = collision_risk_sum(states, start, centre_xy, centres, radius, weight, extent, ego[0], ego[1], ego[2])
    reward = np.empty(k)
    last = np.empty((k, 4))
    for i in range(k):
        offroad = 0.0
        for j in range(steps):
            offroad += states[9, i, j]
        comfort = 0.0
        for c in range(COSTS):
            comfort += weights[2 + c] * costs[c, i]
        reward[i] = -(weights[0] * risk[i] + weights[1] * (offroad / steps) + comfort)
        for f in range(4):  # s, l, v, acc at the option's end
            last[i, f] = states[f, i, steps - 1]
    return reward, last


@jit
def selection_score(q: float, prior_cp: float, parent_visits: int, inv_sqrt_child: float) -> float:
    """Paper Eq. (8): Q~(s, a) + Pr(a) C_p sqrt(2 log N_p / (n_a + 1)).

    `prior_cp` is Pr(a) C_p; `inv_sqrt_child` is 1 / sqrt(n_a + 1) (looked up, not computed)."""
    return q + prior_cp * math.sqrt(2.0 * math.log(max(parent_visits, 1))) * inv_sqrt_child


@jit
def backed_up(reward: float, discount: float, ret: float) -> float:
    """The return one level up the trail: G = r + gamma^(T_o dt) G' (the objective of Eq. (6))."""
    return reward + discount * ret


Tree = tuple[F, F, NDArray[np.int64], F, F, NDArray[np.int64], NDArray[np.int64]]
"""The search tree's node arrays: state (s, l, v, acc), reward, visits, value_sum, q, children, node_depth."""
Expansion = tuple[tuple[F, F], F, int, float, tuple[F, F, F, F, F], tuple[F, float, bool], F]
"""What an expansion scores children with: the path (table, interior), the options, the option
length, dt, the obstacles (centre_xy, centres, radius, weight, extent), the ego's
circles (offsets, radius) with whether a contact is absorbing, and the reward weights
(`node_rewards`)."""
DEFAULT_OPTIONS = np.array([[0.0, 0.0], [-4.0, 0.0]])
"""The default policies a leaf's continuation may follow to the horizon: hold the speed and
lateral offset, or brake as hard as the hardest option."""


@jit
def continuation(expansion: Expansion, state: F, level: int, depth: int, discount: float) -> float:
    """The discounted return of the better of the `DEFAULT_OPTIONS` held from a node's end state,
    from tree level `level` to `depth`, scored level by level as children are: what a leaf carries
    for the rest of the horizon, so that a branch is not judged better for being explored less
    deeply, and a leaf that can still stop is not charged for what holding on would hit."""
    path, _, option_length, dt, obstacles, ego, weights = expansion
    k = DEFAULT_OPTIONS.shape[0]
    at = np.empty((k, 4))
    for i in range(k):
        at[i] = state
    total, scale = np.zeros(k), 1.0
    for d in range(level, depth):
        r, at = node_rewards(
            path[0], path[1], at, DEFAULT_OPTIONS, option_length, dt, d * option_length, obstacles, ego, weights
        )
        total += scale * r
        scale *= discount
    return total.max()


@jit
def search(
    tree: Tree,
    n: int,
    iterations: int,
    expansion: Expansion,
    depth: int,
    discount: float,
    cp_root: F,
    cp_below: F,
    inv_sqrt: F,
    full_horizon: bool,
) -> int:
    """`iterations` MCTS iterations on the tree (the root expanded, `n` nodes in use); returns the
    nodes in use after.

    Selection by Eq. (8) from the root; a leaf is expanded on its second visit (below `depth`) and
    selection continues into one of its new children. The paper's evaluation: the reached node's
    return is its own reward, backed up the trail with `backed_up` into mean returns. With
    `full_horizon`: a newly reached node's return adds its `continuation` to the horizon, and a
    node's Q~ is the best return found below it. The tree is deterministic (exact ego rollouts
    against fixed beliefs) and both default policies are options, so that return is one the
    planner can achieve; a mean would charge a node for the poor children it tried. Ties in
    selection go to the lower option."""
    state, reward, visits, value_sum, q, children, node_depth = tree
    k = expansion[1].shape[0]
    trail = np.empty(depth + 2, dtype=np.int64)
    for _ in range(iterations):
        node, length = 0, 1
        trail[0] = 0
        while True:
            if children[node] < 0:
                # a leaf: expanded on its second visit (below the horizon), else evaluated
                if visits[node] == 0 or node_depth[node] == depth:
                    break
                n = expand(tree, n, node, expansion)
            first = children[node]
            cp = cp_root if node == 0 else cp_below
            best, best_score = first, -np.inf
            for c in range(k):
                child = first + c
                score = selection_score(q[child], cp[c], visits[node], inv_sqrt[visits[child]])
                if score > best_score:
                    best, best_score = child, score
            node = best
            trail[length] = node
            length += 1
            if visits[node] == 0:
                break
        if full_horizon:
            if visits[node] == 0:
                q[node] = reward[node]
                if node_depth[node] < depth:
                    q[node] += discount * continuation(expansion, state[node], node_depth[node], depth, discount)
            # the best return found below each node of the trail, its own continuation included
            for j in range(length - 1, -1, -1):
                i = trail[j]
                visits[i] += 1
                if j < length - 1:
                    q[i] = max(q[i], backed_up(reward[i], discount, q[trail[j + 1]]))
            continue
        ret = reward[node]
        # G_node = r_node + discount * G_next, accumulated from the leaf up (the root's reward is 0)
        for j in range(length - 1, -1, -1):
            i = trail[j]
            visits[i] += 1
            value_sum[i] += ret
            q[i] = value_sum[i] / visits[i]
            if j:
                ret = backed_up(reward[trail[j - 1]], discount, ret)
    return n


@jit
def expand(tree: Tree, n: int, node: int, expansion: Expansion) -> int:
    """Give `node` its K children (contiguous from index n), each with its immediate reward as its
    first Q~ (its evaluation); returns the nodes in use after."""
    state, reward, visits, value_sum, q, children, node_depth = tree
    path, options, option_length, dt, obstacles, ego, weights = expansion
    k = options.shape[0]
    if n + k > reward.shape[0]:
        raise RuntimeError("tree capacity exceeded")
    start = node_depth[node] * option_length
    starts = np.empty((k, 4))
    for c in range(k):  # every child starts where its parent's option ends
        starts[c] = state[node]
    r, last = node_rewards(path[0], path[1], starts, options, option_length, dt, start, obstacles, ego, weights)
    for c in range(k):
        i = n + c
        state[i] = last[c]
        reward[i] = r[c]
        q[i] = r[c]
        visits[i] = 0
        value_sum[i] = 0.0
        children[i] = -1
        node_depth[i] = node_depth[node] + 1
    children[node] = n
    return n + k
