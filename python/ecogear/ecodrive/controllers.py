"""The eco-drive controllers beside the network and cruise control (ecogear.ecodrive.cruise):
the exact MPC in receding horizon (dp), and the DP over each whole stretch the controller has
authority over, with the whole route known (dp-route, the bound)."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..config import Config
from ..cycles import KMH
from .cruise import CruiseControl
from .dp import Lattice, MissionTable, Plan, Weights, lattice_for, solve
from .mission import Mission, band, has_authority
from .physics import DistanceModel
from .setup import EcoSetup
from .sim import Decision, Observation, shield, simulate

FOLLOW_MPS = 1e-5  # the car is on the plan (the band's float32 top moves it by 4e-7 m/s)


def weights_from(cfg: Config, time_w: float) -> Weights:
    e = cfg.ecodrive
    return Weights(time_w, e.band_penalty_j_per_mps, cfg.problem.shift_cost_j,
                   e.terminal_ke_weight)


def authority_steps(hi: np.ndarray, cfg: Config) -> int:
    """The steps of a horizon the controller may plan: up to the first point where it has no
    authority (at least one: the caller has it at step 0)."""
    off = [k for k, h in enumerate(hi) if not has_authority(float(h), cfg.ecodrive)]
    return max(off[0] if off else len(hi), 1)


class _Tables:
    """A mission's DP tables, built once per mission and kept for the next runs of the same
    mission (the time-weight search runs one mission many times)."""

    def __init__(self, cfg: Config, model: DistanceModel) -> None:
        self.cfg, self.model = cfg, model
        self.lattice: Lattice = lattice_for(cfg, model)
        self.horizon = round(cfg.ecodrive.horizon_m / cfg.ecodrive.step_m)
        self._for: tuple[Mission, MissionTable] | None = None

    def of(self, mission: Mission) -> MissionTable:
        if self._for is None or self._for[0] is not mission:
            self._for = (mission, MissionTable(mission, self.model, self.lattice,
                                               self.horizon))
        return self._for[1]


class DPController:
    """The exact MPC: the first step of the DP-optimal plan of the horizon."""

    name = "dp"

    def __init__(self, cfg: Config, model: DistanceModel, time_w: float) -> None:
        self.cfg, self.weights = cfg, weights_from(cfg, time_w)
        self.tables = _Tables(cfg, model)
        self.slack = cfg.ecodrive.grid_slack_kmh * KMH
        self.table: MissionTable | None = None

    def reset(self, mission: Mission) -> None:
        self.table = self.tables.of(mission)

    def plan(self, obs: Observation) -> Plan:
        assert self.table is not None
        n = authority_steps(obs.hi, self.cfg)
        return solve(self.table, obs.i, obs.speed, obs.gear, obs.hi[:n], obs.lo[:n],
                     self.weights, self.slack)

    def decide(self, obs: Observation) -> Decision:
        p = self.plan(obs)
        if not p.feasible:
            return self.fallback(obs)
        return Decision(min(float(p.speeds[1]), float(obs.hi[0])), int(p.gears[0]))

    def fallback(self, obs: Observation) -> Decision:
        """Where nothing on the lattice is reachable (a limit falling as fast as comfort
        braking allows, which the lattice's rounding makes a little faster): the band's top
        as the shield makes it drivable, in the gear that drives that step for the least
        energy and shift cost. Keeping the gear instead cost truck12's dp 0.4 kWh (1 %) on
        `regional`: two braking steps in 11th regenerate half what 6th does. (The lattice
        itself still cannot follow such a limit: its plan dips below the band there.)"""
        model = self.tables.model
        out = shield(model, obs.speed, float(obs.grade[0]), float(obs.hi[0]),
                     float(obs.lo[0]), Decision(float(obs.hi[0]), obs.gear))
        shifted = np.arange(model.num_gears) != obs.gear
        cost = out.costs.energy_j + self.weights.shift_j * shifted
        gear = int(np.argmin(np.where(out.costs.feasible, cost, np.inf))) \
            if out.costs.feasible.any() else out.gear
        return Decision(out.speed, gear)


class RouteDPController(DPController):
    """The DP over the whole stretch ahead that the controller has authority over, with the
    whole route known (its limits' braking envelope from the full route): planned when the
    controller takes over and followed while the car keeps to the plan (where the band is
    narrower than a lattice cell, the plan there is the band's bottom)."""

    name = "dp-route"

    def reset(self, mission: Mission) -> None:
        super().reset(mission)
        # at a stretch's end the kinetic energy is worth what the mission books for it: its
        # face value (the window's κ is the MPC's guess for a horizon that goes on)
        self.weights = dataclasses.replace(self.weights, terminal_ke=1.0)
        e = self.cfg.ecodrive
        self.hi, self.lo = band(mission.limit[1:], mission.set_speed, e,
                                self.cfg.driver.decel_mps2)
        self._plan: tuple[int, Plan] | None = None

    def decide(self, obs: Observation) -> Decision:
        assert self.table is not None
        if self._plan is not None:
            start, p = self._plan
            k = obs.i - start
            if 0 <= k < len(p.gears) and abs(p.speeds[k] - obs.speed) < FOLLOW_MPS \
                    and (k == 0 or p.gears[k - 1] == obs.gear):
                return Decision(min(float(p.speeds[k + 1]), float(obs.hi[0])),
                                int(p.gears[k]))
        hi, lo = self.hi[obs.i:], self.lo[obs.i:]
        n = authority_steps(hi, self.cfg)
        p = solve(self.table, obs.i, obs.speed, obs.gear, hi[:n], lo[:n], self.weights,
                  self.slack)
        if not p.feasible:
            self._plan = None
            return self.fallback(obs)
        # Where the band is narrower than a lattice cell (a limit below the band's bottom
        # and off the lattice: top and bottom are that limit), the plan lies up to a cell
        # below it and the shield lifts the car to the band's bottom: the plan means that
        # speed, and says so, so that it is followed there instead of solved again
        # (truck12's longhaul-hills: 74 solves of the whole stretch a run, 20 s).
        low = lo[:n]
        under = (p.speeds[1:] < low) & (low - p.speeds[1:] < self.tables.lattice.step)
        if under.any():
            p = dataclasses.replace(p, speeds=np.concatenate(
                [p.speeds[:1], np.where(under, low, p.speeds[1:])]))
        self._plan = (obs.i, p)
        return Decision(min(float(p.speeds[1]), float(obs.hi[0])), int(p.gears[0]))


class GearOnlyCruise:
    """Today's ecogear on the road: cruise control's speed (the driver model), the gears from
    the gear-only network, fed the time windows of cruise control's own trajectory (the speed
    every dt along the next N steps, as the gear-only network was trained to read), decided
    at the start of each step along distance."""

    name = "nn-gearshift"

    def __init__(self, s: EcoSetup, gears) -> None:  # gears: an ecogear.nn.controller.NNController
        self.s, self.gears = s, gears
        self.driver = s.driver()

    def reset(self, mission: Mission) -> None:
        s = self.s
        r = simulate(mission, CruiseControl(s.driver()), s.cfg, s.model, s.driver())
        dt = s.model.duration(r.speeds[:-1], r.speeds[1:])
        self.t = np.concatenate([[0.0], np.cumsum(np.where(np.isfinite(dt), dt, 0.0))])
        self.v, self.mission = r.speeds, mission
        self.driver.reset()

    def decide(self, obs: Observation) -> Decision:
        from ..problem import Window

        s, cp = self.s, self.s.cfg.problem
        v1 = self.driver.decide(obs.speed, float(obs.mission.grade[obs.i]), float(obs.hi[0]),
                                obs.set_speed, obs.gear).speed
        times = self.t[obs.i] + cp.dt_s * np.arange(cp.horizon + 1)
        speed = np.interp(times, self.t, self.v)
        pos = np.interp(times[:-1], self.t, np.arange(len(self.t)) * self.mission.step_m)
        step = np.minimum((pos // self.mission.step_m).astype(int), self.mission.num_steps - 1)
        grade = self.mission.grade[step]
        accel = np.diff(speed) / cp.dt_s
        table = s.vehicle.step_table(speed[:-1], accel, grade)
        w = Window(speed[:-1], accel, grade, table, obs.i, float(speed[0]), 0.0)
        return Decision(v1, self.gears.decide(w, obs.gear, 10**6))
