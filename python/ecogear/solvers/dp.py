"""Exact solution of an MPC window (or a whole cycle) by dynamic programming over
(step, gear, steps held), the yardstick for every other method.

Ties go to the lowest gear index. A minimum dwell yields to feasibility: if the held gear
is not allowed at a step, the shift is permitted.
"""

from __future__ import annotations

import numpy as np

from ..problem import Costs


def solve_dp(
    energy: np.ndarray,
    allowed: np.ndarray,
    current_gear: int,
    costs: Costs,
    held_steps: int | None = None,
) -> tuple[np.ndarray, float]:
    """Optimal gear sequence for steps 0..N-1 and its objective (J).

    energy, allowed: (N, G). held_steps: how long the current gear has been engaged
    (None = long enough to shift freely)."""
    n, g_count = energy.shape
    d = max(costs.dwell_steps, 1)
    s0 = d if held_steps is None else min(max(held_steps, 1), d)
    cost = np.where(allowed, energy, np.inf)
    # value[g, s]: cost-to-go from step k with gear g engaged for s steps (index s-1).
    value = np.zeros((g_count, d))
    choice = np.zeros((n, g_count, d), dtype=np.int64)
    gears = np.arange(g_count)
    for k in range(n - 1, -1, -1):
        new = np.full((g_count, d), np.inf)
        for gp in range(g_count):
            for s in range(1, d + 1):
                may_shift = s >= d or not allowed[k, gp]
                nxt_s = np.where(gears == gp, min(s + 1, d), 1)
                c = cost[k] + value[gears, nxt_s - 1]
                c = c + np.where(gears == gp, 0.0, costs.shift_cost_j)
                if not may_shift:
                    c = np.where(gears == gp, c, np.inf)
                best = int(np.argmin(c))
                choice[k, gp, s - 1] = best
                new[gp, s - 1] = c[best]
        value = new
    seq = np.empty(n, dtype=np.int64)
    gp, s = current_gear, s0
    for k in range(n):
        g = int(choice[k, gp, s - 1])
        seq[k] = g
        s = min(s + 1, d) if g == gp else 1
        gp = g
    return seq, float(value[current_gear, s0 - 1])
