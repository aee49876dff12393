"""What every eco-drive run builds first from a config: the vehicle, its step model along
distance, eco-map (the gears outside the controller's authority and the baselines'), the
driver model, and missions from route names."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from ..config import Config
from ..cycles import KMH, load_cycle
from ..problem import CycleProblem, costs_from
from ..solvers.ecomap import EcoMapController, EcoMapParams, EcoMapTable, tune_eco_map
from ..vehicle import Vehicle
from .mission import Mission, load_mission
from .physics import DistanceModel, steady_time_weight
from .sim import DriverModel


@dataclass
class EcoSetup:
    cfg: Config
    vehicle: Vehicle
    model: DistanceModel
    eco_map: EcoMapParams
    table: EcoMapTable

    @property
    def horizon(self) -> int:
        return round(self.cfg.ecodrive.horizon_m / self.cfg.ecodrive.step_m)

    @property
    def time_weight(self) -> float:
        """The configured time weight, or the derived one at the set speed (W)."""
        e = self.cfg.ecodrive
        return e.time_weight_w or float(steady_time_weight(self.model,
                                                           e.set_speed_kmh * KMH))

    def driver(self) -> DriverModel:
        """A fresh driver model (its eco-map keeps a debounce state: one per run)."""
        eco = EcoMapController(self.vehicle, self.table, self.eco_map, costs_from(self.cfg))
        return DriverModel(self.model, eco)

    def mission(self, spec: str) -> Mission:
        return load_mission(self.cfg.cycle_path(spec), self.cfg, self.vehicle.top_speed_mps)

    def missions(self, specs: Sequence[str]) -> list[Mission]:
        return [self.mission(s) for s in specs]


def eco_setup(cfg: Config, eco_map: EcoMapParams | None = None,
              progress: Callable[[int], None] | None = None) -> EcoSetup:
    """eco_map: the shift map's hysteresis from an earlier run; else grid-searched on the
    config's gear-only training cycles, as `ecogear-eval --controller eco-map` does (the
    calibration a truck maker ships; the eco-drive routes are never used for it)."""
    vehicle = Vehicle(cfg)
    model = DistanceModel(vehicle, cfg.ecodrive.step_m)
    table = EcoMapTable(vehicle)
    if eco_map is None:
        dt, n = cfg.problem.dt_s, cfg.problem.horizon
        problems = [CycleProblem(load_cycle(cfg.cycle_path(c), dt, vehicle), vehicle, n)
                    for c in cfg.training.cycles]
        eco_map = tune_eco_map(vehicle, table, problems, costs_from(cfg), progress)
    return EcoSetup(cfg, vehicle, model, eco_map, table)
