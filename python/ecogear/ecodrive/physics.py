"""One step of the eco-drive problem: Δs metres from speed v0 to v1 at constant acceleration,
in every gear, with the vehicle's own force and motor model (ecogear.vehicle).

    a = (v1² - v0²) / (2 Δs),   v̄ = (v0 + v1) / 2,   Δt = 2 Δs / (v0 + v1),
    F = δ m a + A v̄² + m g (sin α + f cos α),

the motor at v̄ in each gear (eq. 2 and 6 of the paper, as Vehicle.operating_points), its
energy P_m(T, ω) Δt with the torque saturated at the envelope (regeneration down to the
envelope, the friction brake takes the rest). A gear is feasible when the motor stays within
its speed limit at the step's highest speed and the traction torque within its envelope. This
is the time-step model of the gear-only problem with the step's length fixed instead of its
duration: the same piecewise-linear speed in time, the same mid-step force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..motor import SPEED_FLOOR_RAD_S
from ..vehicle import LIMIT_TOL, STANDSTILL_MPS, Vehicle

NEWTON_STEPS = 6  # the power limit's root to rounding from the plateau's (a test holds it)


@dataclass(frozen=True)
class StepCosts:
    """Every gear's figures for steps (v0 -> v1 over Δs on a grade): last axis the gear."""

    energy_j: np.ndarray  # motor energy, torque saturated at the envelope
    feasible: np.ndarray  # speed limit and traction envelope kept
    dt_s: np.ndarray  # the step's duration (no gear axis)
    accel_mps2: np.ndarray  # (no gear axis)
    torque_nm: np.ndarray
    speed_rad_s: np.ndarray


@dataclass(frozen=True)
class ReachTerms:
    """DistanceModel.reach's constants: the force's terms in v1, and the envelope's limits
    as speeds times ratio (w r = v k)."""

    alpha: float  # δm / (2 Δs) + A / 4
    half_dm_ds: float  # δm / (2 Δs)
    quarter_aero: float  # A / 4
    mg: float
    roll: float
    plateau_force_per_k: float  # T_c η / r: the plateau's wheel force per unit of ratio
    power_eta: float  # P η: the power limit's F v̄
    corner_w_r: float  # the plateau's end, motor speed times wheel radius
    w_limit_r: float  # the speed limit (no tolerance), motor speed times wheel radius

    @classmethod
    def of(cls, vehicle: Vehicle, step_m: float) -> ReachTerms:
        v, mot = vehicle.cfg.vehicle, vehicle.motor
        half_dm_ds = v.rotating_mass_factor * v.mass_kg / (2.0 * step_m)
        plateau = min(mot.peak_torque, mot.peak_power / SPEED_FLOOR_RAD_S)
        corner = max(mot.peak_power / mot.peak_torque, SPEED_FLOOR_RAD_S)
        r, eta = v.wheel_radius_m, v.transmission_efficiency
        return cls(half_dm_ds + 0.25 * v.aero_coeff_kg_per_m, half_dm_ds,
                   0.25 * v.aero_coeff_kg_per_m, v.mass_kg * v.gravity_mps2,
                   v.rolling_resistance, plateau * eta / r, mot.peak_power * eta,
                   corner * r, mot.max_speed * r)


class DistanceModel:
    """The step model of a vehicle for steps of `step_m` metres, with the driver's comfort
    limits on acceleration and braking."""

    def __init__(self, vehicle: Vehicle, step_m: float) -> None:
        cfg: Config = vehicle.cfg
        self.vehicle = vehicle
        self.step_m = float(step_m)
        self.accel_max = cfg.driver.accel_mps2
        self.decel_max = cfg.driver.decel_mps2
        v = cfg.vehicle
        self.delta_m = v.rotating_mass_factor * v.mass_kg
        self.num_gears = vehicle.num_gears
        # _one's per-gear constants
        self._trac = vehicle.ratios * v.transmission_efficiency
        self._w_limit = vehicle.motor.max_speed * (1 + LIMIT_TOL)
        self.reach_terms = ReachTerms.of(vehicle, self.step_m)

    def accel(self, v0: np.ndarray, v1: np.ndarray) -> np.ndarray:
        v0, v1 = np.asarray(v0, dtype=float), np.asarray(v1, dtype=float)
        return (v1 * v1 - v0 * v0) / (2.0 * self.step_m)

    def duration(self, v0: np.ndarray, v1: np.ndarray) -> np.ndarray:
        """Δt of a step (inf where it starts and ends at standstill)."""
        total = np.asarray(v0, dtype=float) + np.asarray(v1, dtype=float)
        with np.errstate(divide="ignore"):
            return np.where(total > 0, 2.0 * self.step_m / np.where(total > 0, total, 1.0),
                            np.inf)

    def steps(self, v0: np.ndarray, v1: np.ndarray, grade: np.ndarray) -> StepCosts:
        """Energy and feasibility of steps from v0 to v1 (broadcast together) in each gear."""
        if np.ndim(v0) == 0 and np.ndim(v1) == 0 and np.ndim(grade) == 0:
            return self._one(float(v0), float(v1), float(grade))
        v0, v1, grade = np.broadcast_arrays(np.asarray(v0, dtype=float),
                                            np.asarray(v1, dtype=float),
                                            np.asarray(grade, dtype=float))
        a = self.accel(v0, v1)
        v_mid = 0.5 * (v0 + v1)
        dt = self.duration(v0, v1)
        force = self.vehicle.wheel_force(v_mid, a, grade)
        op = self.vehicle.operating_points(v_mid, np.maximum(v0, v1), force)
        energy = op.power_w * np.where(np.isfinite(dt), dt, 0.0)[..., None]
        return StepCosts(energy, op.feasible, dt, a, op.torque_nm, op.speed_rad_s)

    def _one(self, v0: float, v1: float, grade: float) -> StepCosts:
        """steps() of one step: the same terms as Vehicle.wheel_force and operating_points
        (and as the generated C's shield) on the G gears without NumPy's per-call overhead
        for arrays this small (a closed loop calls it every step); the power polynomial is
        summed in another order, which moves the energy by rounding only (a test holds the
        two within 1e-12)."""
        veh, cv = self.vehicle, self.vehicle.cfg.vehicle
        poly = veh.motor.poly
        a = (v1 * v1 - v0 * v0) / (2.0 * self.step_m)
        v_mid = 0.5 * (v0 + v1)
        dt = 2.0 * self.step_m / (v0 + v1) if v0 + v1 > 0 else math.inf
        root = math.sqrt(1.0 + grade * grade)
        if v_mid > STANDSTILL_MPS or a > 0:
            force = (cv.rotating_mass_factor * cv.mass_kg * a
                     + cv.aero_coeff_kg_per_m * v_mid ** 2
                     + cv.mass_kg * cv.gravity_mps2 * (grade / root
                                                       + cv.rolling_resistance * (1.0 / root)))
        else:
            force = 0.0
        tw = force * cv.wheel_radius_m
        w = v_mid * veh.ratios / cv.wheel_radius_m
        t_req = tw / self._trac if tw >= 0 else tw * cv.transmission_efficiency / veh.ratios
        t_max = np.minimum(veh.motor.peak_torque,
                           veh.motor.peak_power / np.maximum(w, SPEED_FLOOR_RAD_S))
        speed_ok = max(v0, v1) * veh.ratios / cv.wheel_radius_m <= self._w_limit
        feasible = speed_ok & (t_req <= t_max * (1 + LIMIT_TOL))
        torque = np.clip(t_req, -t_max, t_max)
        t, ws = torque / poly.torque_scale, w / poly.speed_scale
        r = poly.rho
        power = (r[0, 0] + ws * (r[0, 1] + ws * r[0, 2])
                 + t * (r[1, 0] + ws * (r[1, 1] + ws * r[1, 2])
                        + t * (r[2, 0] + ws * (r[2, 1] + ws * r[2, 2]))))
        energy = power * (dt if math.isfinite(dt) else 0.0)
        return StepCosts(energy, feasible, np.float64(dt), np.float64(a), torque, w)

    def comfort_range(self, v0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The end speeds the driver's comfort limits allow from v0."""
        v0 = np.asarray(v0, dtype=float)
        two_ds = 2.0 * self.step_m
        lo = np.sqrt(np.maximum(v0 * v0 - two_ds * self.decel_max, 0.0))
        hi = np.sqrt(v0 * v0 + two_ds * self.accel_max)
        return lo, hi

    def strongest(self, v0: float, prefer: int) -> int:
        """The gear that pulls hardest at speed v0 (envelope torque times ratio, the motor
        within its speed limit there), `prefer` among equals (the constant-power range), else
        the lowest index; the tallest gear if none turns slowly enough."""
        veh = self.vehicle
        w = veh.motor_speed(np.asarray(v0, dtype=float))
        ok = w <= veh.motor.max_speed * (1 + LIMIT_TOL)
        pull = np.where(ok, veh.motor.max_torque(w) * veh.ratios, -np.inf)
        if not ok.any():
            return self.num_gears - 1
        best = pull >= pull.max() * (1 - LIMIT_TOL)
        return int(prefer) if 0 <= prefer < len(best) and best[prefer] else int(np.argmax(best))

    def reach(self, v0: float, grade: float, gear: int) -> float:
        """The highest end speed `gear` can drive from v0 within the comfort limits (-inf if
        not even the slowest end speed comfort allows), in closed form, so that the shield's
        worst path costs about as much as its usual one (a bisection took 2 x 26 step
        evaluations, the generated C's worst case).

        The force F(v1) is a quadratic rising in v1 and the envelope falls with it, so the
        drivable end speeds are those below one boundary: the root of F(v1) = T_c k η / r
        while the motor is on its torque plateau, else (beyond the corner speed) of
        F(v1) v̄ = P η, the gear-free power limit, by NEWTON_STEPS of Newton's method from
        the plateau's root (h is convex and rising there, so the steps fall monotonically
        onto the root); then the motor's speed limit. The boundary is the envelope's own
        (without LIMIT_TOL), so the speed returned passes the feasibility test."""
        lo, hi = (float(x) for x in self.comfort_range(v0))
        c = self.reach_terms
        k = float(self.vehicle.ratios[gear])
        if v0 * k / self.vehicle.cfg.vehicle.wheel_radius_m > self._w_limit:
            return -math.inf  # the motor over its speed limit already (steps' own test)
        root = math.sqrt(1.0 + grade * grade)
        # F(v) = alpha v² + beta v + gamma0 (the quadratic's terms in v1)
        gamma0 = (c.quarter_aero - c.half_dm_ds) * v0 * v0 + c.mg * (grade / root
                                                                    + c.roll * (1.0 / root))
        beta = 2.0 * c.quarter_aero * v0
        gamma = gamma0 - c.plateau_force_per_k * k
        disc = beta * beta - 4.0 * c.alpha * gamma
        v = -math.inf
        if disc >= 0.0:
            den = beta + math.sqrt(disc)
            v = -2.0 * gamma / den if den > 0.0 else 0.0
            if 0.5 * (v0 + v) * k > c.corner_w_r:  # beyond the plateau: the power limit
                for _ in range(NEWTON_STEPS):
                    f = (c.alpha * v + beta) * v + gamma0
                    vm = 0.5 * (v0 + v)
                    v -= (f * vm - c.power_eta) / ((2.0 * c.alpha * v + beta) * vm + 0.5 * f)
        v = min(v, c.w_limit_r / k)
        if v >= hi:
            return hi
        if v >= lo:
            return v
        # below comfort braking only the standstill's zero force can still drive it
        return lo if self.steps(v0, lo, grade).feasible[gear] else -math.inf

    def max_effort(self, v0: float, v1: float, grade: float, prefer: int) -> tuple[int, float]:
        """Where the asked end speed v1 is beyond every gear: of the gear that pulls hardest
        at v1 (among those that can spin to it) and the one that does at v0, the one that
        reaches furthest, and its reach (the first on a tie)."""
        best, best_r = -1, -np.inf
        for g in dict.fromkeys((self.strongest(max(v0, v1), prefer),
                                self.strongest(v0, prefer))):
            r = self.reach(v0, grade, g)
            if r > best_r:
                best, best_r = g, r
        if not np.isfinite(best_r):  # not even comfort braking: brake at the comfort limit
            best_r = float(self.comfort_range(v0)[0])
        return best, best_r

def steady_time_weight(model: DistanceModel, speed: np.ndarray) -> np.ndarray:
    """The time weight λ (W) at which cruising steadily at `speed` on a flat road minimises
    energy + λ time per metre in the best gear: d/dv [(P(v) + λ) / v] = 0, so
    λ = v P'(v) - P(v), with P the battery power (a central difference of 0.1 km/h)."""
    v = np.atleast_1d(np.asarray(speed, dtype=float))
    h = 0.05 / 3.6

    def power(u: np.ndarray) -> np.ndarray:
        st = model.steps(u, u, np.zeros_like(u))
        return np.where(st.feasible, st.energy_j, np.inf).min(-1) / st.dt_s

    lam = v * (power(v + h) - power(v - h)) / (2.0 * h) - power(v)
    return lam if np.ndim(speed) else lam[0]
