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
from .cycles import Cycle, window_index
from .preview import Preview, measured_signals
from .vehicle import StepTable, Vehicle


@dataclass(frozen=True)
class Window:
    """What a controller sees at step t: the preview and its energy table (computed from the
    preview, not from the true trace), and what the car measures now."""

    speed_mps: np.ndarray  # (N,) step start speeds
    accel_mps2: np.ndarray  # (N,)
    grade: np.ndarray  # (N,)
    table: StepTable  # (N, G)
    t: int = 0  # decision time (step index)
    speed_now: float = 0.0  # measured, float32-rounded
    accel_last: float = 0.0  # acceleration over the last step, float32-rounded


@dataclass(frozen=True)
class Costs:
    shift_cost_j: float
    dwell_steps: int  # steps a gear must be held after a shift (0 or 1 = no constraint)


def costs_from(cfg: Config) -> Costs:
    p = cfg.problem
    dwell = math.ceil(p.min_dwell_s / p.dt_s - 1e-9) if p.min_dwell_s > 0 else 0
    return Costs(p.shift_cost_j, dwell)


class CycleProblem:
    """A cycle with its true step table, padded at the end with standstill for the last
    windows, and the windows a preview model gives the controller (default: the truth)."""

    def __init__(self, cycle: Cycle, vehicle: Vehicle, horizon: int,
                 preview: Preview | None = None) -> None:
        self.cycle = cycle
        self.vehicle = vehicle
        self.horizon = horizon
        self.preview = preview
        pad = horizon
        self.speed = np.concatenate([cycle.step_speed_mps, np.zeros(pad)])
        self.accel = np.concatenate([cycle.accel_mps2, np.zeros(pad)])
        self.grade = np.concatenate([cycle.grade, np.zeros(pad)])
        self.table = vehicle.step_table(self.speed, self.accel, self.grade)
        self.num_steps = cycle.num_steps
        self.speed_now, self.accel_last = measured_signals(cycle)
        if preview is None or preview.model == "perfect":
            self.pred_speed = self.pred_accel = None
        else:
            self.pred_speed, self.pred_accel = preview.windows(cycle, self.speed, self.accel)
            idx = window_index(self.num_steps, horizon)
            # The grade ahead is the map's (known to the controller); speeds are predicted.
            self.pred_grade = self.grade[idx]
            self.pred_table = vehicle.step_table(self.pred_speed, self.pred_accel,
                                                 self.pred_grade)

    def true_window(self, t: int) -> Window:
        s = slice(t, t + self.horizon)
        return Window(self.speed[s], self.accel[s], self.grade[s], self.table[s], t,
                      float(self.speed_now[t]), float(self.accel_last[t]))

    def window(self, t: int) -> Window:
        """The controller's window at decision time t (the preview's)."""
        if self.pred_speed is None:
            return self.true_window(t)
        return Window(self.pred_speed[t], self.pred_accel[t], self.pred_grade[t],
                      self.pred_table[t], t, float(self.speed_now[t]),
                      float(self.accel_last[t]))

    def windows_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every decision time's controller window as (T, N) speed, accel, grade."""
        if self.pred_speed is not None:
            return self.pred_speed, self.pred_accel, self.pred_grade
        idx = window_index(self.num_steps, self.horizon)
        return self.speed[idx], self.accel[idx], self.grade[idx]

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
