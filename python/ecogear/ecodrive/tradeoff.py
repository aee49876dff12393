"""Energy at equal trip time: the time weight λ of a controller found per mission so that its
trip time equals a reference's (cruise control's), and the energy-time front over λ.

A controller that arrives later saves energy by going slower (about 1.4 % for a 40 t truck
on a 30 km hilly route per percent of time), so a saving is only a saving at the same trip
time. The trip time falls with λ; the search brackets the target and closes in by regula
falsi on log λ (Illinois), then reports the objective interpolated to the target time
between the two runs closest to it on either side.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from .sim import MissionResult

TIME_TOL = 2e-4  # of the target trip time: the runs count as at it
# A saving at equal trip time is reported as one only within this of the target (%): a
# controller that cannot get there within the time weights searched is not comparable.
EQUAL_TIME_PCT = 0.5
MAX_RUNS = 12


def off_trip_time(entry: dict) -> float | None:
    """A calibrated controller's miss of the target trip time in % (its evaluation entry's
    time_error_pct) where it exceeds EQUAL_TIME_PCT, so its saving and gap are not
    comparable; None where it is at the time (or was not calibrated)."""
    off = entry.get("time_error_pct")
    return off if off is not None and abs(off) > EQUAL_TIME_PCT else None


@dataclass(frozen=True)
class Calibrated:
    time_w: float  # the λ of the run kept
    result: MissionResult  # that run
    objective_j: float  # the objective interpolated to the target time
    booked_energy_j: float  # the same for the booked energy
    runs: list[tuple[float, float, float]]  # (λ, trip time, objective) of every run

    @property
    def time_error(self) -> float:
        """The kept run's trip time relative to the target, minus one."""
        return self.result.time_s / self.target_s - 1.0

    target_s: float = 0.0


def at_trip_time(run: Callable[[float], MissionResult], target_s: float, lo_w: float,
                 hi_w: float, limits: tuple[float, float] = (0.0, math.inf)) -> Calibrated:
    """The run whose trip time is the target's within TIME_TOL (or the closest of MAX_RUNS),
    λ starting in [lo_w, hi_w], widened by factors of 4 until it brackets the target but not
    beyond `limits` (a controller that cannot reach the target there keeps its time error,
    which the tables show)."""
    runs: dict[float, MissionResult] = {}

    def at(w: float) -> float:
        if w not in runs:
            runs[w] = run(w)
        return runs[w].time_s - target_s

    a, b = lo_w, hi_w
    fa, fb = at(a), at(b)
    while fa < 0 and len(runs) < MAX_RUNS and a > limits[0]:  # too fast at the low weight
        b, fb = a, fa
        a = max(a / 4.0, limits[0])
        fa = at(a)
    while fb > 0 and len(runs) < MAX_RUNS and b < limits[1]:  # too slow at the high weight
        a, fa = b, fb
        b = min(b * 4.0, limits[1])
        fb = at(b)
    ga, gb = fa, fb  # the working values Illinois halves
    side = 0  # -1: the last run replaced a, 1: it replaced b
    while len(runs) < MAX_RUNS and min(abs(fa), abs(fb)) > TIME_TOL * target_s \
            and fa > 0 > fb:
        la, lb = math.log(a), math.log(b)
        c = math.exp((la * gb - lb * ga) / (gb - ga))
        if not a < c < b:
            c = math.sqrt(a * b)
        fc = at(c)
        if fc > 0:
            a, fa, ga = c, fc, fc
            if side == -1:
                gb /= 2.0
            side = -1
        else:
            b, fb, gb = c, fc, fc
            if side == 1:
                ga /= 2.0
            side = 1
    w_best = min(runs, key=lambda w: abs(runs[w].time_s - target_s))
    slow = [w for w in runs if runs[w].time_s >= target_s]
    fast = [w for w in runs if runs[w].time_s < target_s]
    obj, booked = runs[w_best].objective_j, runs[w_best].booked_energy_j
    if slow and fast:  # interpolate between the closest run on either side
        s = runs[max(slow)]
        f = runs[min(fast)]
        t = (target_s - s.time_s) / (f.time_s - s.time_s)
        obj = s.objective_j + t * (f.objective_j - s.objective_j)
        booked = s.booked_energy_j + t * (f.booked_energy_j - s.booked_energy_j)
    history = sorted((w, r.time_s, r.objective_j) for w, r in runs.items())
    return Calibrated(w_best, runs[w_best], obj, booked, history, target_s=target_s)
