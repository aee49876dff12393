"""Cruise control, the baseline every eco-drive figure is measured at (its trip time): the
driver model as a controller. Its own module, so that what only drives cruise control (the
code generator's golden horizons) does not import the DP's compiled kernels."""

from __future__ import annotations

from .mission import Mission
from .sim import Decision, DriverModel, Observation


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
