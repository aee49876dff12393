"""The eco-drive closed loop along distance: every controller runs the same way.

At each point the controller is given the ECU's horizon (the grade and speed limit of the
next K steps), the speed now, the gear and the set speed, and asks for the speed at the end
of the step and the gear for it. The shield (the same rule as the generated C) clips the
speed to the band and the limit, to the comfort limits (a limit beats comfort braking) and
to what the vehicle can do, and moves the gear to one that can drive the step. The plant
then books the step with the same model the MPC uses (ecogear.ecodrive.physics).

Where the controller has no authority -- a stop or a slow zone close ahead (the band's top
below ecodrive.min_speed_kmh), or on the way back up to the band after one -- the driver
model drives: it accelerates at its comfort limit towards the set speed (or the limit, if
lower), brakes in time for every lower limit and stop ahead, and stands at stops; eco-map
chooses the gear. That part is the same for every controller.

A mission reports trip time, motor energy, shifts and their cost, the kinetic energy it ends
with (a flying route books the difference to its start speed at face value) and the band
and limit violations: a step ending above the band's top or the limit, or below the band's
bottom when the vehicle could have stayed in it (a climb beyond its power is no violation).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..config import Config
from ..cycles import KMH
from ..solvers.ecomap import EcoMapController
from .mission import Mission, band, has_authority
from .physics import DistanceModel, StepCosts

TOL_MPS = 1e-4  # a violation is a speed beyond its bound by more than this


@dataclass(frozen=True)
class Observation:
    """What a controller is told at point i (mission and table: for the exact references
    only; the network and the C read the horizon, the speed, the gear and the set speed)."""

    i: int
    speed: float
    gear: int
    grade: np.ndarray  # (K,) float32
    limit: np.ndarray  # (K,) float32
    hi: np.ndarray  # (K,) float32: the band of every step's end speed
    lo: np.ndarray
    set_speed: float
    mission: Mission


@dataclass(frozen=True)
class Decision:
    speed: float  # the end speed asked for
    gear: int
    scores: np.ndarray | None = None  # per gear, higher is better (the shield's fallback)


class Controller(Protocol):
    name: str

    def reset(self, mission: Mission) -> None: ...

    def decide(self, obs: Observation) -> Decision: ...


@dataclass(frozen=True)
class Shielded:
    speed: float
    gear: int
    clipped: bool  # the speed was moved
    regeared: bool  # the gear was moved
    costs: StepCosts  # of the step v0 -> speed, every gear (what the plant books)


def shield(model: DistanceModel, v0: float, grade: float, hi: float, lo: float,
           want: Decision) -> Shielded:
    """The decision made drivable: the speed clipped to [lo, hi] and to the comfort limits (a
    limit beats comfort braking); if no gear can drive that, the strongest gear at as much
    speed as it can; then the asked gear if it can drive the step, else the best-scoring
    gear that can (the lowest index if no scores)."""
    c_lo, c_hi = (float(x) for x in model.comfort_range(v0))
    v1 = min(max(want.speed, lo), hi)
    v1 = min(max(v1, c_lo), c_hi)
    v1 = min(v1, hi)
    g_count = model.num_gears
    st = model.steps(v0, v1, grade)
    feasible = st.feasible
    if not feasible.any():  # beyond the vehicle: the strongest gear, as fast as it can
        g, reach = model.max_effort(v0, v1, grade, int(want.gear))
        v1 = float(min(reach, hi))
        st = model.steps(v0, v1, grade)
        feasible = st.feasible.copy()
        feasible[g] = True
    gear = int(want.gear)
    if not 0 <= gear < g_count or not feasible[gear]:
        scores = want.scores if want.scores is not None else -np.arange(g_count, dtype=float)
        gear = int(np.argmax(np.where(feasible, scores, -np.inf)))
    return Shielded(v1, gear, abs(v1 - want.speed) > TOL_MPS, gear != want.gear, st)


class DriverModel:
    """Cruise towards min(set speed, limit), in time for every lower limit ahead, at the
    driver's comfort limits and within the vehicle's power; the gear by eco-map. Outside the
    controller's authority every controller is driven by it, and cruise control is it."""

    def __init__(self, model: DistanceModel, gears: EcoMapController) -> None:
        self.model, self.gears = model, gears

    def reset(self) -> None:
        self.gears.restart()

    def speed(self, v0: float, hi: float, set_speed: float) -> float:
        c_lo, c_hi = (float(x) for x in self.model.comfort_range(v0))
        goal = min(set_speed, hi)
        return min(min(max(goal, c_lo), c_hi), hi)

    def gear(self, v0: float, v1: float, grade: float, gear: int) -> int:
        st = self.model.steps(v0, v1, grade)
        v_mid = 0.5 * (v0 + v1)
        force = float(self.model.vehicle.wheel_force(np.array(v_mid),
                                                     self.model.accel(v0, v1),
                                                     np.array(grade)))
        return self.gears.choose(v_mid, force, st.feasible, gear)

    def decide(self, v0: float, grade: float, hi: float, set_speed: float,
               gear: int) -> Decision:
        v1 = self.speed(v0, hi, set_speed)
        feasible = self.model.steps(v0, v1, grade).feasible
        if not feasible.any():  # beyond the vehicle: as fast as the strongest gear can
            g, reach = self.model.max_effort(v0, v1, grade, gear)
            return Decision(float(min(reach, hi)), g)
        return Decision(v1, self.gear(v0, v1, grade, gear))


@dataclass
class MissionResult:
    controller: str
    mission: str
    time_s: float
    energy_j: float  # motor energy
    ke_end_j: float  # the kinetic energy short at the end (flying: vs the start speed), J
    shifts: int
    shift_cost_j: float
    over_violations: int  # ends above the band's top or the limit
    under_violations: int  # ends below the band's bottom when the vehicle could stay in it
    clipped: int  # decisions the shield moved (speed)
    regeared: int  # decisions the shield moved (gear)
    engaged_steps: int
    speeds: np.ndarray = field(repr=False)  # (M+1,)
    gears: np.ndarray = field(repr=False)  # (M,)
    engaged: np.ndarray = field(repr=False)  # (M,)

    @property
    def booked_energy_j(self) -> float:
        """Motor energy with the kinetic energy difference at the end booked at face value."""
        return self.energy_j + self.ke_end_j

    @property
    def objective_j(self) -> float:
        """What every controller optimises at a given trip time: booked energy + shifts."""
        return self.booked_energy_j + self.shift_cost_j

    def summary(self) -> dict:
        return {"time_s": self.time_s, "energy_kwh": self.energy_j / 3.6e6,
                "booked_energy_kwh": self.booked_energy_j / 3.6e6,
                "objective_kwh": self.objective_j / 3.6e6, "shifts": self.shifts,
                "over_violations": self.over_violations,
                "under_violations": self.under_violations, "clipped": self.clipped,
                "regeared": self.regeared, "engaged_steps": self.engaged_steps,
                "mean_speed_kmh": self.mission_length_m / self.time_s / KMH}

    mission_length_m: float = 0.0


def simulate(mission: Mission, controller: Controller, cfg: Config, model: DistanceModel,
             driver: DriverModel, initial_gear: int | None = None,
             progress: Callable[[int], None] | None = None) -> MissionResult:
    e = cfg.ecodrive
    k = round(e.horizon_m / e.step_m)
    decel = cfg.driver.decel_mps2
    shift_j = cfg.problem.shift_cost_j
    m = mission.num_steps
    g_count = model.num_gears
    speeds = np.empty(m + 1)
    gears = np.empty(m, np.int64)
    engaged_at = np.zeros(m, bool)
    v = mission.start_speed
    gear = g_count - 1 if initial_gear is None else initial_gear
    if v > 0:  # a flying start: the gear eco-map would cruise in
        gear = driver.gear(v, v, float(mission.grade[0]), gear)
    controller.reset(mission)
    driver.reset()
    time_s = energy = 0.0
    shifts = over = under = clipped = regeared = 0
    engaged = False
    speeds[0] = v
    grades, limits = mission.horizons(k)  # every point's horizon and band, once
    his, los = band(limits, mission.set_speed, e, decel)
    for i in range(m):
        if v == 0.0:
            time_s += float(mission.stop_s[i])
        grade_h, limit_h, hi, lo = grades[i], limits[i], his[i], los[i]
        g_step = float(mission.grade[i])
        hi0, lo0 = float(hi[0]), float(lo[0])
        if not has_authority(hi0, e):
            engaged = False
        elif not engaged and v >= lo0 - TOL_MPS:
            engaged = True
        if engaged:
            obs = Observation(i, v, gear, grade_h, limit_h, hi, lo, mission.set_speed, mission)
            want = controller.decide(obs)
            out = shield(model, v, g_step, hi0, lo0, want)
            clipped += out.clipped
            regeared += out.regeared
            v1, g = out.speed, out.gear
            # below the band, though the strongest gear could have stayed in it
            if v1 < lo0 - TOL_MPS and model.max_effort(v, lo0, g_step, g)[1] >= lo0 - TOL_MPS:
                under += 1
        else:
            d = driver.decide(v, g_step, hi0, mission.set_speed, gear)
            out = shield(model, v, g_step, hi0, 0.0, d)
            v1, g = out.speed, out.gear
        if v1 > hi0 + TOL_MPS or v1 > float(limit_h[0]) + TOL_MPS:
            over += 1
        st = out.costs
        energy += float(st.energy_j[g])
        time_s += float(st.dt_s)
        if g != gear:
            shifts += 1
        gear, v = g, v1
        speeds[i + 1], gears[i], engaged_at[i] = v, g, engaged
        if progress is not None:
            progress(1)
    half_dm = 0.5 * model.delta_m
    # ending slower than it started owes the kinetic energy it is short of, faster is a credit
    ke_end = half_dm * (mission.start_speed ** 2 - v * v) if mission.flying else 0.0
    return MissionResult(controller.name, mission.name, time_s, energy, ke_end, shifts,
                         shift_j * shifts, over, under, clipped, regeared,
                         int(engaged_at.sum()), speeds, gears, engaged_at,
                         mission_length_m=mission.length_m)
