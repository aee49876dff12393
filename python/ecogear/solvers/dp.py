"""Exact solution of an MPC window (or a whole cycle) by dynamic programming over
(step, gear, steps held), the yardstick for every other method.

Ties go to the lowest gear index. A minimum dwell yields to feasibility: if the held gear
is not allowed at a step, the shift is permitted.
"""

from __future__ import annotations

import numba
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
    d = max(costs.dwell_steps, 1)
    s0 = d if held_steps is None else min(max(held_steps, 1), d)
    allowed = np.ascontiguousarray(allowed, dtype=np.bool_)
    cost = np.where(allowed, np.asarray(energy, dtype=np.float64), np.inf)
    return _solve(cost, allowed, int(current_gear), float(costs.shift_cost_j), d, s0)


# In numba: a closed loop calls this every step (12 gears: 3 ms a window in NumPy, where the
# arrays are too small for its vector calls to pay). The arithmetic is NumPy's: the same
# additions in the same order (energy + cost-to-go, then + shift cost or + 0.0), the same
# first-minimum argmin (a NaN counts as the least), so the plans and objectives are the
# bits the NumPy version gave.
@numba.njit(cache=True)
def _solve(cost: np.ndarray, allowed: np.ndarray, current_gear: int, shift_j: float, d: int,
           s0: int) -> tuple[np.ndarray, float]:
    n, g_count = cost.shape
    # value[g, s]: cost-to-go from step k with gear g engaged for s steps (index s-1).
    value = np.zeros((g_count, d))
    new = np.empty((g_count, d))
    choice = np.zeros((n, g_count, d), dtype=np.int64)
    c = np.empty(g_count)
    for k in range(n - 1, -1, -1):
        for gp in range(g_count):
            for s in range(1, d + 1):
                may_shift = s >= d or not allowed[k, gp]
                for g in range(g_count):
                    if g == gp:
                        c[g] = (cost[k, g] + value[g, min(s + 1, d) - 1]) + 0.0
                    elif may_shift:
                        c[g] = (cost[k, g] + value[g, 0]) + shift_j
                    else:
                        c[g] = np.inf
                best = 0
                for g in range(1, g_count):
                    if c[g] < c[best] or (np.isnan(c[g]) and not np.isnan(c[best])):
                        best = g
                choice[k, gp, s - 1] = best
                new[gp, s - 1] = c[best]
        value, new = new, value
    seq = np.empty(n, dtype=np.int64)
    gp, s = current_gear, s0
    for k in range(n):
        g = choice[k, gp, s - 1]
        seq[k] = g
        s = min(s + 1, d) if g == gp else 1
        gp = g
    return seq, value[current_gear, s0 - 1]
