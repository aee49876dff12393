"""A VECTO-style predictive cruise control rule, the baseline a truck maker ships beside
cruise control (VECTO's PCC, its declaration defaults: 8 km/h under and 5 km/h over the set
speed, never below 50 km/h, 1,500 m of preview), reading only the ECU's horizon; eco-map
chooses the gear.

- Crest coasting (VECTO's use case 1): a descent ahead within the preview that pulls the
  vehicle faster than the set speed when coasting (its grade below VECTO's "min slope",
  where rolling and air resistance at the set speed balance gravity); if coasting from here
  (zero traction) reaches the descent at no less than the band's bottom, and coasting on
  through the visible descent gains back the set speed, coast now: the descent pays for the
  speed lost before the crest.
- Downhill acceleration (VECTO's use cases 2 and 3): wherever coasting would hold or raise
  the speed above the set speed, coast instead of braking, up to the band's top; above the
  set speed, coast back down to it before driving again.
- Otherwise cruise control.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import Config
from ..cycles import KMH
from .mission import Mission
from .physics import DistanceModel
from .sim import Decision, DriverModel, Observation

TOL_MPS = 1e-6


class PCCRule:
    name = "pcc"

    def __init__(self, cfg: Config, model: DistanceModel, driver: DriverModel) -> None:
        self.cfg, self.model, self.driver = cfg, model, driver
        v = cfg.vehicle
        self.mg, self.f, self.aero = v.mass_kg * v.gravity_mps2, v.rolling_resistance, \
            v.aero_coeff_kg_per_m
        e = cfg.ecodrive
        self.under = e.under_kmh * KMH
        self.v_min = e.min_speed_kmh * KMH

    def reset(self, mission: Mission) -> None:
        self.driver.reset()

    def coast(self, v0: float, grade: float) -> float:
        """The end speed of a step with zero wheel force from v0 (0 if it stops)."""
        ds, dm, a = self.model.step_m, self.model.delta_m, self.aero
        root = math.sqrt(1.0 + grade * grade)
        road = self.mg * (grade / root + self.f / root)
        # dm (v1^2 - v0^2) / (2 ds) + a ((v0 + v1) / 2)^2 + road = 0, for v1
        qa = dm / (2.0 * ds) + a / 4.0
        qb = a * v0 / 2.0
        qc = a * v0 * v0 / 4.0 - dm * v0 * v0 / (2.0 * ds) + road
        disc = qb * qb - 4.0 * qa * qc
        if disc < 0.0:
            return 0.0
        return max((-qb + math.sqrt(disc)) / (2.0 * qa), 0.0)

    def min_slope(self, v: float) -> float:
        """The grade on which coasting holds the speed v: road force + air drag = 0."""
        # sin α + f cos α = sqrt(1 + f²) sin(α + atan f) = -A v² / (m g)
        x = -self.aero * v * v / self.mg / math.sqrt(1.0 + self.f * self.f)
        return math.tan(math.asin(max(min(x, 1.0), -1.0)) - math.atan(self.f))

    def _crest_ahead(self, v0: float, grade: np.ndarray, v_set: float, lo: float) -> bool:
        below = np.flatnonzero(grade < self.min_slope(v_set))
        if len(below) == 0 or below[0] == 0:
            return False
        start = int(below[0])
        end = start
        while end < len(grade) and grade[end] < self.min_slope(v_set):
            end += 1
        v = v0
        for k in range(start):  # coast to the descent
            v = self.coast(v, float(grade[k]))
        if v < max(lo, self.v_min) - TOL_MPS:
            return False
        for k in range(start, end):  # and on through what is visible of it
            v = self.coast(v, float(grade[k]))
        return v >= v_set - TOL_MPS

    def decide(self, obs: Observation) -> Decision:
        v0, v_set = obs.speed, obs.set_speed
        hi, lo = float(obs.hi[0]), float(obs.lo[0])
        grade = float(obs.grade[0])
        v_coast = self.coast(v0, grade)
        target = min(v_set, hi)
        if v_coast >= target - TOL_MPS and v0 >= target - TOL_MPS:
            v1 = min(v_coast, hi)  # downhill: coast, brake only at the band's top
        elif v0 > target + TOL_MPS:
            v1 = max(v_coast, target)  # above the set speed: coast back down to it
        elif self._crest_ahead(v0, obs.grade, v_set, lo):
            v1 = max(v_coast, lo)  # crest coasting
        else:
            return self.driver.decide(v0, grade, hi, v_set, obs.gear)
        v1 = min(v1, hi)
        return Decision(v1, self.driver.gear(v0, v1, grade, obs.gear))
