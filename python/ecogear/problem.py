"""The gearshift MIMPC (paper eqs. 12-14) on a cycle: per window of N steps, the
outer-convexified per-gear energies f_i, the allowed gears, and the objective

    x_N = sum_k sum_i b_ik E_ik  +  shift_cost * (number of gear changes, incl. the first)

The accumulated energy x_0 only adds a constant, so windows start from x_0 = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import Config
from .cycles import Cycle
from .vehicle import StepTable, Vehicle


@dataclass(frozen=True)
class Window:
    """What a controller sees at step t: the preview and its energy table."""

    speed_mps: np.ndarray  # (N,) step start speeds
    accel_mps2: np.ndarray  # (N,)
    grade: np.ndarray  # (N,)
    table: StepTable  # (N, G)


@dataclass(frozen=True)
class Costs:
    shift_cost_j: float
    dwell_steps: int  # steps a gear must be held after a shift (0 or 1 = no constraint)


def costs_from(cfg: Config) -> Costs:
    p = cfg.problem
    dwell = math.ceil(p.min_dwell_s / p.dt_s - 1e-9) if p.min_dwell_s > 0 else 0
    return Costs(p.shift_cost_j, dwell)


class CycleProblem:
    """A cycle with its step table, padded at the end with standstill for the last windows."""

    def __init__(self, cycle: Cycle, vehicle: Vehicle, horizon: int) -> None:
        self.cycle = cycle
        self.vehicle = vehicle
        self.horizon = horizon
        pad = horizon
        self.speed = np.concatenate([cycle.step_speed_mps, np.zeros(pad)])
        self.accel = np.concatenate([cycle.accel_mps2, np.zeros(pad)])
        self.grade = np.concatenate([cycle.grade, np.zeros(pad)])
        self.table = vehicle.step_table(self.speed, self.accel, self.grade)
        self.num_steps = cycle.num_steps

    def window(self, t: int) -> Window:
        s = slice(t, t + self.horizon)
        return Window(self.speed[s], self.accel[s], self.grade[s], self.table[s])

    @property
    def cycle_table(self) -> StepTable:
        return self.table[: self.num_steps]


def sequence_objective(
    energy: np.ndarray, gears: np.ndarray, current_gear: int, shift_cost: float
) -> float:
    """Objective of a gear sequence over a window or cycle (energy + shift costs)."""
    gears = np.asarray(gears)
    e = float(energy[np.arange(len(gears)), gears].sum())
    shifts = int(np.count_nonzero(np.diff(np.concatenate([[current_gear], gears]))))
    return e + shift_cost * shifts
