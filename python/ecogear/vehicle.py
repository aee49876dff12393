"""Longitudinal EV model (paper eqs. 1-6) and the per-step, per-gear energy f_i.

A step k runs from speed v_k to v_k + a_k*dt. The required wheel force comes from eq. (1)
solved for F_t + F_b at the mid-step speed (which makes the travelled distance exact for a
piecewise-linear trace). Motor torque per gear follows eq. (2); when braking, the motor
regenerates down to its envelope and the mechanical brake takes the rest. The motor speed is
eq. (6). Energy per step is the fitted polynomial P_m(T, n) times dt.

Transmission losses: eq. (2) multiplies by eta_t in both directions. Physically the losses
always reduce the power that arrives, so when regenerating we use T_m = T_w*eta_t/i instead
of T_w/(eta_t*i); this is the one deviation from the paper's equations.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import Config
from .motor import Motor

# Below this mid-step speed, with no acceleration, the car stands and the brakes hold it.
STANDSTILL_MPS = 1e-3
# Relative slack on the motor's speed limit and torque envelope (rounding, not physics).
LIMIT_TOL = 1e-9


@dataclass(frozen=True)
class StepTable:
    """Everything a solver needs about a sequence of steps, for every gear.

    energy_j[k, g]: motor energy of step k in gear g (torque saturated if infeasible);
    feasible[k, g]: gear g respects the motor's speed limit and torque envelope;
    allowed[k, g]: feasible, or -- where no gear is -- the least-bad gears (speed-feasible,
    the most wheel torque, torque saturated). Solvers choose only allowed gears.
    """

    energy_j: np.ndarray
    feasible: np.ndarray
    allowed: np.ndarray
    torque_nm: np.ndarray
    speed_rad_s: np.ndarray

    @property
    def num_steps(self) -> int:
        return self.energy_j.shape[0]

    def __getitem__(self, s: slice) -> StepTable:
        return StepTable(
            self.energy_j[s], self.feasible[s], self.allowed[s], self.torque_nm[s],
            self.speed_rad_s[s],
        )


@dataclass(frozen=True)
class OperatingPoints:
    """The motor in every gear (last axis) for a wheel force at a speed."""

    torque_nm: np.ndarray  # saturated at the envelope
    speed_rad_s: np.ndarray
    t_max_nm: np.ndarray  # the envelope at that speed
    power_w: np.ndarray  # electrical, P_m(T, n)
    speed_ok: np.ndarray  # within the speed limit
    feasible: np.ndarray  # and within the torque envelope


class Vehicle:
    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        v = cfg.vehicle
        self.motor = Motor(cfg.motor, Path(cfg.base_dir))
        self.ratios = np.array(v.gear_ratios, dtype=float) * v.final_drive
        self.num_gears = len(v.gear_ratios)
        # Top speed: motor speed limit in the tallest gear.
        self.top_speed_mps = self.motor.max_speed * v.wheel_radius_m / self.ratios.min()

    def wheel_force(self, speed: np.ndarray, accel: np.ndarray, grade: np.ndarray) -> np.ndarray:
        """F_t + F_b needed to follow (speed, accel) on a grade (rise over run), eq. (1)."""
        v = self.cfg.vehicle
        # sin and cos of alpha = atan(grade), as the generated C computes them
        root = np.sqrt(1.0 + grade * grade)
        moving = speed > STANDSTILL_MPS
        road = v.mass_kg * v.gravity_mps2 * (grade / root + v.rolling_resistance * (1.0 / root))
        force = (
            v.rotating_mass_factor * v.mass_kg * accel
            + v.aero_coeff_kg_per_m * speed**2
            + road
        )
        # At standstill the brakes hold the car; nothing is drawn from the motor.
        return np.where(moving | (accel > 0), force, 0.0)

    def motor_speed(self, speed_mps: np.ndarray) -> np.ndarray:
        """Eq. (6) in rad/s, for every gear: shape (..., G)."""
        return np.asarray(speed_mps)[..., None] * self.ratios / self.cfg.vehicle.wheel_radius_m

    def step_table(
        self, speed: np.ndarray, accel: np.ndarray, grade: np.ndarray | None = None
    ) -> StepTable:
        """Energy and feasibility of each step (start speed, constant accel) in each gear."""
        dt = self.cfg.problem.dt_s
        speed = np.asarray(speed, dtype=float)
        accel = np.asarray(accel, dtype=float)
        grade = np.zeros_like(speed) if grade is None else np.asarray(grade, dtype=float)
        v_end = np.maximum(speed + accel * dt, 0.0)
        v_mid = 0.5 * (speed + v_end)
        force = self.wheel_force(v_mid, accel, grade)
        op = self.operating_points(v_mid, np.maximum(speed, v_end), force)
        speed_ok, feasible = op.speed_ok, op.feasible
        energy = op.power_w * dt
        allowed = feasible.copy()
        none = ~feasible.any(axis=-1)
        if none.any():
            # The trace is beyond the vehicle: the speed-feasible gears that pull hardest
            # (the most wheel torque, t_max * ratio; equal in the constant-power range), so no
            # controller can book less energy by delivering less.
            pull = np.where(speed_ok, op.t_max_nm * self.ratios, -np.inf)
            most = pull.max(axis=-1, keepdims=True)
            fallback = speed_ok & (pull >= most * (1 - LIMIT_TOL))
            # Over-speed in every gear (beyond top speed): the tallest gear.
            tallest = np.zeros_like(fallback)
            tallest[..., -1] = True
            fallback = np.where(fallback.any(axis=-1, keepdims=True), fallback, tallest)
            allowed = np.where(none[..., None], fallback, feasible)
        return StepTable(energy, feasible, allowed, op.torque_nm, op.speed_rad_s)

    def operating_points(self, v_mid: np.ndarray, v_peak: np.ndarray,
                         force: np.ndarray) -> OperatingPoints:
        """Every gear's motor operating point for a wheel force at a (mid-step) speed, eqs.
        (2) and (6): shape (..., G). v_peak: the highest speed of the step (speed limit)."""
        cv = self.cfg.vehicle
        tw = (np.asarray(force) * cv.wheel_radius_m)[..., None]
        w = self.motor_speed(v_mid)
        eta = cv.transmission_efficiency
        t_req = np.where(tw >= 0, tw / (self.ratios * eta), tw * eta / self.ratios)
        t_max = self.motor.max_torque(w)
        speed_ok = self.motor_speed(v_peak) <= self.motor.max_speed * (1 + LIMIT_TOL)
        feasible = speed_ok & (t_req <= t_max * (1 + LIMIT_TOL))
        # Regeneration down to the envelope; the friction brake takes the rest.
        torque = np.clip(t_req, -t_max, t_max)
        return OperatingPoints(torque, w, t_max, self.motor.power(torque, w), speed_ok, feasible)
