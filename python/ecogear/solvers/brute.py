"""Enumerates every gear sequence of a window: the check on DP (G**N sequences)."""

from __future__ import annotations

import itertools

import numpy as np

from ..problem import Costs, sequence_objective


def solve_brute_force(
    energy: np.ndarray, allowed: np.ndarray, current_gear: int, costs: Costs,
    held_steps: int | None = None,
) -> tuple[np.ndarray, float]:
    n, g_count = energy.shape
    d = max(costs.dwell_steps, 1)
    best, best_seq = np.inf, None
    for seq in itertools.product(range(g_count), repeat=n):
        if not all(allowed[k, g] for k, g in enumerate(seq)):
            continue
        if not _dwell_ok(seq, allowed, current_gear, d, held_steps):
            continue
        obj = sequence_objective(energy, np.array(seq), current_gear, costs.shift_cost_j)
        if obj < best:
            best, best_seq = obj, np.array(seq)
    return best_seq, float(best)


def _dwell_ok(seq, allowed, current_gear, d, held_steps) -> bool:
    held = d if held_steps is None else min(max(held_steps, 1), d)
    prev = current_gear
    for k, g in enumerate(seq):
        if g != prev:
            if held < d and allowed[k, prev]:
                return False
            held = 1
        else:
            held = min(held + 1, d)
        prev = g
    return True
