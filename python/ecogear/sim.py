"""Closed loop: every controller runs the same way. At step t it sees the preview window and
the current gear and returns the gear for step t; the simulator applies it and integrates
energy with the same model the MPC uses.

The controller sees the preview's window (problem.window); energy, feasibility and
disallowed gears are booked on the true trace (problem.table).

The simulator enforces the minimum dwell for every controller alike (a shift requested
before the dwell has elapsed is held back, unless the held gear is not allowed) and counts,
but never hides, a controller that picks a gear that is not allowed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .problem import Costs, CycleProblem, Window


class Controller(Protocol):
    name: str
    # False for a controller that reads only the current step (a shift schedule reads the
    # driver's torque request now): it gets the true window whatever the preview.
    uses_preview: bool

    def decide(self, window: Window, gear: int, held_steps: int) -> int:
        """Gear (0-based) for the first step of the window."""
        ...

    # Optional: prepare(problem) before a run, prepare(None) after it, for a controller that
    # computes what it reads of the true trace for the whole run at once (eco-map, the rule).


@dataclass
class SimResult:
    controller: str
    cycle: str
    gears: np.ndarray
    energy_j: float
    objective_j: float
    shifts: int
    infeasible_steps: int
    disallowed_steps: int
    dwell_overrides: int
    solve_s: np.ndarray = field(repr=False)

    def summary(self) -> dict:
        ms = self.solve_s * 1e3
        return {
            "energy_kwh": self.energy_j / 3.6e6,
            "objective_kwh": self.objective_j / 3.6e6,
            "shifts": self.shifts,
            "infeasible_steps": self.infeasible_steps,
            "disallowed_steps": self.disallowed_steps,
            "dwell_overrides": self.dwell_overrides,
            "solve_ms": {
                "mean": float(ms.mean()),
                "p50": float(np.median(ms)),
                "max": float(ms.max()),
            },
        }


def simulate(
    problem: CycleProblem,
    controller: Controller,
    costs: Costs,
    initial_gear: int = 0,
    progress: Callable[[int], None] | None = None,
) -> SimResult:
    prepare = getattr(controller, "prepare", None)
    if prepare is not None:  # a controller that computes what it can for the whole run
        prepare(problem)
        try:
            return _run(problem, controller, costs, initial_gear, progress)
        finally:
            prepare(None)
    return _run(problem, controller, costs, initial_gear, progress)


def _run(problem: CycleProblem, controller: Controller, costs: Costs, initial_gear: int,
         progress: Callable[[int], None] | None) -> SimResult:
    table = problem.table
    d = max(costs.dwell_steps, 1)
    n = problem.num_steps
    gears = np.empty(n, dtype=np.int64)
    solve_s = np.empty(n)
    gear, held = initial_gear, d
    shifts = overrides = 0
    for t in range(n):
        w = problem.window(t) if getattr(controller, "uses_preview", True) \
            else problem.true_window(t)
        t0 = time.perf_counter()
        g = int(controller.decide(w, gear, held))
        solve_s[t] = time.perf_counter() - t0
        if g != gear and held < d and table.allowed[t, gear]:
            g = gear
            overrides += 1
        if g != gear:
            shifts += 1
            held = 1
        else:
            held = min(held + 1, d)
        gears[t] = gear = g
        if progress is not None:
            progress(1)
    idx = np.arange(n)
    energy = float(table.energy_j[idx, gears].sum())
    return SimResult(
        controller=controller.name,
        cycle=problem.cycle.name,
        gears=gears,
        energy_j=energy,
        objective_j=energy + costs.shift_cost_j * shifts,
        shifts=shifts,
        infeasible_steps=int(np.count_nonzero(~table.feasible[idx, gears])),
        disallowed_steps=int(np.count_nonzero(~table.allowed[idx, gears])),
        dwell_overrides=overrides,
        solve_s=solve_s,
    )
