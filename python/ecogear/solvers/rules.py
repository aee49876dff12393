"""Rule-based shift schedule (the paper's baseline) and its grid-searched variant.

Thresholds are fractions of the motor speed limit, so one schedule serves any gear count:
with demand = required torque / available torque in the current gear (0..1),
    threshold = (upshift_fraction + demand_gain * demand) * max motor speed;
upshift when the current gear spins above it, downshift when the next lower gear would spin
below threshold - hysteresis_fraction * max speed. One gear change per step at most. A gear
that is not allowed is replaced by the nearest allowed one.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..config import RulesConfig
from ..motor import Motor
from ..problem import Costs, CycleProblem, Window
from ..vehicle import Vehicle
from .tuning import grid_search


def nearest_allowed(allowed_row: np.ndarray, gear: int) -> int:
    if allowed_row[gear]:
        return gear
    idx = np.flatnonzero(allowed_row)
    return int(idx[np.argmin(np.abs(idx - gear) * 2 + (idx < gear))])


@dataclass(frozen=True)
class RuleParams:
    upshift_fraction: float
    demand_gain: float
    hysteresis_fraction: float

    @classmethod
    def from_config(cls, cfg: RulesConfig) -> RuleParams:
        return cls(cfg.upshift_fraction, cfg.demand_gain, cfg.hysteresis_fraction)


_DEMANDS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _demand(problem: CycleProblem, motor: Motor) -> np.ndarray:
    """(T, G): the torque demand (of the envelope, within 0..1) of every true step of the
    cycle in every gear, as RuleController.decide computes it step by step."""
    hit = _DEMANDS.get(problem)
    if hit is not None and hit[0] is motor:
        return hit[1]
    n = problem.num_steps
    t = problem.table
    demand = np.clip(t.torque_nm[:n] / motor.max_torque(t.speed_rad_s[:n]), 0.0, 1.0)
    _DEMANDS[problem] = (motor, demand)
    return demand


class RuleController:
    uses_preview = False  # reads the current step's demand only, never the preview

    def __init__(self, vehicle: Vehicle, params: RuleParams, name: str = "rule") -> None:
        self.name = name
        self.params = params
        self.motor = vehicle.motor
        self.num_gears = vehicle.num_gears
        self._demand: np.ndarray | None = None  # the run's demands (prepare)

    def prepare(self, problem: CycleProblem | None) -> None:
        """Called by the simulator before a run over `problem` (every step's demand in every
        gear at once, shared by the controllers of a grid search) and with None after it."""
        self._demand = None if problem is None else _demand(problem, self.motor)

    def decide(self, window: Window, gear: int, held_steps: int) -> int:
        p = self.params
        w = window.table.speed_rad_s[0]
        if self._demand is not None:
            demand = float(self._demand[window.t, gear])
        else:
            torque = window.table.torque_nm[0, gear]
            demand = min(max(torque / float(self.motor.max_torque(w[gear])), 0.0), 1.0)
        limit = self.motor.max_speed
        up = (p.upshift_fraction + p.demand_gain * demand) * limit
        down = up - p.hysteresis_fraction * limit
        g = gear
        if g < self.num_gears - 1 and w[g] > up:
            g += 1
        elif g > 0 and w[g - 1] < down:
            g -= 1
        return nearest_allowed(window.table.allowed[0], g)


RULE_GRID = {
    "upshift_fraction": (0.10, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6),
    "demand_gain": (0.0, 0.1, 0.2, 0.3, 0.45, 0.6),
    "hysteresis_fraction": (0.02, 0.05, 0.1, 0.15),
}


def tune_rules(
    vehicle: Vehicle,
    problems: Sequence[CycleProblem],
    costs: Costs,
    progress: Callable[[int], None] | None = None,
) -> tuple[RuleParams, float]:
    """Grid search of the schedule on the given (training) cycles; minimises the summed
    closed-loop objective. Returns the best parameters and that objective (J)."""
    best, obj = grid_search(lambda **p: RuleController(vehicle, RuleParams(**p), "rule-tuned"),
                            RULE_GRID, problems, costs, progress)
    return RuleParams(**best), obj
