"""The eco-drive controllers beside the network: cruise control, the exact MPC in receding
horizon (dp), and the DP over each whole stretch the controller has authority over, with the
whole route known (dp-route, the bound)."""

from __future__ import annotations

import numpy as np

from ..config import Config
from ..cycles import KMH
from .dp import Lattice, MissionTable, Plan, Weights, lattice_for, solve
from .mission import Mission, band, has_authority
from .physics import DistanceModel
from .sim import Decision, DriverModel, Observation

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


class CruiseControl:
    """Cruise control: the driver model at the set speed (or the limit), eco-map's gears."""

    name = "cc"

    def __init__(self, driver: DriverModel) -> None:
        self.driver = driver

    def reset(self, mission: Mission) -> None:
        self.driver.reset()

    def decide(self, obs: Observation) -> Decision:
        return self.driver.decide(obs.speed, float(obs.mission.grade[obs.i]), float(obs.hi[0]),
                                  obs.set_speed, obs.gear)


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
        if not p.feasible:  # nothing on the lattice is reachable: the shield's fallback
            return Decision(float(obs.hi[0]), obs.gear)
        return Decision(min(float(p.speeds[1]), float(obs.hi[0])), int(p.gears[0]))


class RouteDPController(DPController):
    """The DP over the whole stretch ahead that the controller has authority over, with the
    whole route known (its limits' braking envelope from the full route): planned when the
    controller takes over and followed while the car keeps to the plan."""

    name = "dp-route"

    def reset(self, mission: Mission) -> None:
        super().reset(mission)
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
            return Decision(float(obs.hi[0]), obs.gear)
        self._plan = (obs.i, p)
        return Decision(min(float(p.speeds[1]), float(obs.hi[0])), int(p.gears[0]))
