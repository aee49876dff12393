"""`eco-map`: the static economy shift schedule a calibration engineer would ship.

Offline, for every cell of a (vehicle speed, wheel force) grid, every gear's electrical power
is computed from the motor map (the model every solver uses), and the economy gear of the
cell is the allowed one that draws the least. On the road the schedule reads only the
current step, the driver's demand now (as `rule` does), looks its cell up and shifts to the
economy gear with hysteresis:
- the saving must pay back the shift cost within `hold_s` seconds (saving > shift cost /
  hold_s) and be at least `deadband` of the current gear's power;
- the same economy gear must have been asked for `persist` steps in a row (a debounce).
A gear that is not allowed at the step is left at once for the best allowed one. The three
parameters are grid-searched in closed loop on the training cycles, as rule-tuned's are.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..problem import Costs, CycleProblem, Window
from ..vehicle import Vehicle
from .tuning import grid_search

KMH = 1 / 3.6
SPEED_CELL_KMH = 1.0
FORCE_CELL = 0.0025  # of the vehicle's weight m g (a quarter of a percent of grade)
FORCE_RANGE = 0.4  # cells span +-0.4 m g (a 40 % climb, or hard braking)

ECO_GRID = {"hold_s": (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0),
            "deadband": (0.0, 0.02, 0.05),
            "persist": (1, 2, 3, 5)}


@dataclass(frozen=True)
class EcoMapParams:
    hold_s: float
    deadband: float
    persist: int


class EcoMapTable:
    """Every gear's electrical power (W; inf where the gear cannot drive it) on the grid."""

    def __init__(self, vehicle: Vehicle) -> None:
        v = vehicle.cfg.vehicle
        self.weight = v.mass_kg * v.gravity_mps2
        top = vehicle.top_speed_mps / KMH
        self.speeds = np.arange(0.0, top + SPEED_CELL_KMH, SPEED_CELL_KMH) * KMH
        k = round(FORCE_RANGE / FORCE_CELL)
        self.forces = np.arange(-k, k + 1) * FORCE_CELL * self.weight
        vs, fs = np.meshgrid(self.speeds, self.forces, indexing="ij")
        op = vehicle.operating_points(vs, vs, fs)
        self.power_w = np.where(op.feasible, op.power_w, np.inf)

        # every cycle's step powers, computed once for all the controllers on this table
        # (a grid search runs 84 of them over the same cycles)
        self._steps: weakref.WeakKeyDictionary[CycleProblem, np.ndarray] = \
            weakref.WeakKeyDictionary()

    def cell(self, speed: float, force: float) -> np.ndarray:
        """The gears' power in the cell nearest to (speed, force). Plain Python arithmetic:
        the eco-drive driver model calls it every step (cells() is for whole cycles)."""
        i = min(max(round(speed / (SPEED_CELL_KMH * KMH)), 0), len(self.speeds) - 1)
        j = min(max(round(force / (FORCE_CELL * self.weight)) + len(self.forces) // 2, 0),
                len(self.forces) - 1)
        return self.power_w[i, j]

    def cells(self, speed: np.ndarray, force: np.ndarray) -> np.ndarray:
        """cell() of many points at once: (..., G). np.rint rounds half to even, as round()."""
        i = np.clip(np.rint(speed / (SPEED_CELL_KMH * KMH)), 0, len(self.speeds) - 1)
        j = np.clip(np.rint(force / (FORCE_CELL * self.weight)) + len(self.forces) // 2, 0,
                    len(self.forces) - 1)
        return self.power_w[i.astype(np.int64), j.astype(np.int64)]

    def step_powers(self, problem: CycleProblem) -> np.ndarray:
        """(T, G): what EcoMapController.choose compares at every true step of the cycle,
        the allowed gears' power in the step's cell (inf for the others; 0 for the allowed
        ones where none of them is in the map), as decide() computes it step by step."""
        out = self._steps.get(problem)
        if out is None:
            n = problem.num_steps
            v_mid, force = demand(problem.vehicle, problem.speed[:n], problem.accel[:n],
                                  problem.grade[:n])
            allowed = problem.table.allowed[:n]
            out = np.where(allowed, self.cells(v_mid, force), np.inf)
            none = ~np.isfinite(out).any(axis=1)
            out[none] = np.where(allowed[none], 0.0, np.inf)
            self._steps[problem] = out
        return out


def demand(vehicle: Vehicle, v0: np.ndarray, a0: np.ndarray,
           grade: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mid-step speed and the wheel force the driver asks for, of steps starting at v0
    with acceleration a0 (the end speed not below 0)."""
    v_mid = 0.5 * (v0 + np.maximum(v0 + a0 * vehicle.cfg.problem.dt_s, 0.0))
    return v_mid, vehicle.wheel_force(v_mid, a0, grade)


class EcoMapController:
    uses_preview = False  # reads the current step's demand only, never the preview
    name = "eco-map"

    def __init__(self, vehicle: Vehicle, table: EcoMapTable, params: EcoMapParams,
                 costs: Costs) -> None:
        self.vehicle, self.table, self.params = vehicle, table, params
        self.threshold_w = costs.shift_cost_j / params.hold_s
        self._asked, self._count = -1, 0
        self._powers: np.ndarray | None = None  # the run's step powers (prepare)

    def prepare(self, problem: CycleProblem | None) -> None:
        """Called by the simulator before a run over `problem` (the steps' powers at once,
        which decide() then reads by the window's step) and with None after it."""
        self._powers = None if problem is None else self.table.step_powers(problem)

    def decide(self, window: Window, gear: int, held_steps: int) -> int:
        if window.t == 0:  # a new run: the debounce starts over
            self.restart()
        if self._powers is not None:
            return self._choose(self._powers[window.t], window.table.allowed[0], gear)
        v_mid, force = demand(self.vehicle, np.asarray(window.speed_mps[0], float),
                              np.asarray(window.accel_mps2[0], float),
                              np.asarray(window.grade[0], float))
        return self.choose(float(v_mid), float(force), window.table.allowed[0], gear)

    def restart(self) -> None:
        """A new run: the debounce starts over."""
        self._asked, self._count = -1, 0

    def choose(self, v_mid: float, force: float, allowed: np.ndarray, gear: int) -> int:
        """The gear for a step of mid-step speed v_mid and wheel force `force` (N) whose
        allowed gears are `allowed`, from the current gear: the map's economy gear with the
        hysteresis. Also what the eco-drive baselines shift by (ecogear.ecodrive)."""
        power = np.where(allowed, self.table.cell(v_mid, force), np.inf)
        if not np.isfinite(power).any():  # outside the map's feasible cells
            power = np.where(allowed, 0.0, np.inf)
        return self._choose(power, allowed, gear)

    def _choose(self, power: np.ndarray, allowed: np.ndarray, gear: int) -> int:
        best = int(power.argmin())
        if not allowed[gear]:
            self._asked, self._count = -1, 0
            return best
        p = self.params
        saving = power[gear] - power[best]  # inf: the map's cell has the gear out of reach
        wants = best != gear and saving > self.threshold_w and (
            np.isinf(saving) or saving > p.deadband * abs(power[gear]))
        if not wants:
            self._asked, self._count = -1, 0
            return gear
        self._count = self._count + 1 if best == self._asked else 1
        self._asked = best
        if self._count >= p.persist:
            self._asked, self._count = -1, 0
            return best
        return gear


def tune_eco_map(vehicle: Vehicle, table: EcoMapTable, problems: Sequence[CycleProblem],
                 costs: Costs, progress: Callable[[int], None] | None = None) -> EcoMapParams:
    """The map's hysteresis grid-searched on the (training) cycles."""
    best, _ = grid_search(lambda **p: EcoMapController(vehicle, table, EcoMapParams(**p),
                                                       costs),
                          ECO_GRID, problems, costs, progress)
    return EcoMapParams(**best)
