"""A driving cycle as a speed trace in time (the type the loaders return and the driver
model builds from a route)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Cycle:
    name: str
    dt_s: float
    speed_mps: np.ndarray  # samples 0, dt, 2dt, ...
    grade: np.ndarray  # per step (len(speed) - 1), rise over run

    @property
    def num_steps(self) -> int:
        return len(self.speed_mps) - 1

    @property
    def duration_s(self) -> float:
        return self.num_steps * self.dt_s

    @property
    def distance_km(self) -> float:
        v = self.speed_mps
        return float(np.sum(0.5 * (v[1:] + v[:-1])) * self.dt_s / 1000.0)

    @property
    def accel_mps2(self) -> np.ndarray:
        return np.diff(self.speed_mps) / self.dt_s

    @property
    def step_speed_mps(self) -> np.ndarray:
        return self.speed_mps[:-1]
