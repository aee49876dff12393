"""Training windows of the eco-drive network: horizons of the training routes at random
points, each with a random set speed, time weight, speed now and gear, in the form both the
network (its input vector) and its loss (the window's grade, band and authority) read.

Later rounds add the states the network itself drives into (ecogear.ecodrive.train), so it
learns where its own closed loop goes, not only where random states lie."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cycles import KMH
from .features import inputs
from .mission import Mission, band
from .physics import steady_time_weight
from .setup import EcoSetup

SPEED_BELOW_KMH = 5.0  # a window's speed now lies up to this far below its band
SET_SPEED_SPREAD_KMH = 8.0  # set speeds are drawn within this of the configured one


@dataclass(frozen=True)
class WindowSet:
    x: np.ndarray  # (W, inputs) float32
    grade: np.ndarray  # (W, K)
    hi: np.ndarray
    lo: np.ndarray
    steps: np.ndarray  # (W,) steps with authority (>= 1)
    v0: np.ndarray  # (W,)
    gear: np.ndarray  # (W,)
    time_w: np.ndarray  # (W,)

    def __len__(self) -> int:
        return len(self.gear)


def concat(sets: list[WindowSet]) -> WindowSet:
    return WindowSet(*(np.concatenate([getattr(s, f) for s in sets])
                       for f in WindowSet.__dataclass_fields__))


def log_uniform(rng: np.random.Generator, lo: float, hi: float, n: int) -> np.ndarray:
    """n draws log-uniform in [lo, hi] (float64): the training's time weights and factors."""
    return np.exp(rng.uniform(np.log(lo), np.log(hi), n))


def authority(hi: np.ndarray, v_min: float) -> np.ndarray:
    """Steps with authority per horizon (..., K): up to the first end speed bound below
    v_min, at least 1."""
    off = hi < np.float32(v_min)
    first = np.where(off.any(-1), np.argmax(off, -1), hi.shape[-1])
    return np.maximum(first, 1)


def make_windows(s: EcoSetup, missions: list[Mission],
                 points: list[np.ndarray], rng: np.random.Generator,
                 states: list[tuple[np.ndarray, np.ndarray, float]] | None = None
                 ) -> WindowSet:
    """The windows at `points` of each mission. With `states` (per mission: the speeds,
    gears and time weight of a closed loop at those points, at the mission's set speed)
    those; else the set speed, the speed now and the gear drawn, and the time weight: the
    derived one at that set speed times a factor from ecodrive.time_weight_span."""
    cfg, vehicle = s.cfg, s.vehicle
    e = cfg.ecodrive
    k = round(e.horizon_m / e.step_m)
    g_count = vehicle.num_gears
    parts = []
    for mi, (mission, pts) in enumerate(zip(missions, points, strict=True)):
        if len(pts) == 0:
            continue
        hz = [mission.horizon(int(i), k) for i in pts]
        grade = np.stack([h[0] for h in hz])
        limit = np.stack([h[1] for h in hz])
        n = len(pts)
        lo_f, hi_f = e.time_weight_span
        if states is None:
            v_set = (e.set_speed_kmh
                     + rng.uniform(-SET_SPEED_SPREAD_KMH, SET_SPEED_SPREAD_KMH, n)) * KMH
            base = e.time_weight_w or steady_time_weight(s.model, v_set)
            time_w = base * log_uniform(rng, lo_f, hi_f, n)
        else:
            v_set = np.full(n, mission.set_speed)
            time_w = np.full(n, states[mi][2])
        hi, lo = band(limit, v_set, e, cfg.driver.decel_mps2)
        if states is None:
            v0 = rng.uniform(lo[:, 0] - SPEED_BELOW_KMH * KMH, hi[:, 0])
            v0 = np.maximum(v0, (e.min_speed_kmh - e.grid_slack_kmh) * KMH)
            # a gear that can turn at v0 (the motor's speed limit)
            w = vehicle.motor_speed(v0)
            ok = w <= vehicle.motor.max_speed
            gear = np.array([rng.choice(np.flatnonzero(r)) if r.any() else g_count - 1
                             for r in ok])
        else:
            v0, gear = states[mi][0], states[mi][1]
        keep = hi[:, 0] >= np.float32(e.min_speed_kmh * KMH)
        steps = authority(hi, e.min_speed_kmh * KMH)
        x = inputs(grade, hi, v0, v_set, time_w, gear, g_count)
        parts.append(WindowSet(x[keep], grade[keep], hi[keep], lo[keep], steps[keep],
                               v0[keep].astype(np.float32), gear[keep],
                               time_w[keep].astype(np.float32)))
    return concat(parts)
