"""Routes along distance, the way truck missions are defined, and the driver model that turns
one into the time trace (a Cycle) every controller sees.

A route file is a VECTO driving cycle along distance: a header naming its columns (any order,
`#` comments allowed), then one row per point:

    <s>      distance from the start, m (increasing)
    <v>      target speed from this point on, km/h; 0 marks a stop here
    <grad>   road grade at this point, percent (optional; linear in between, as VECTO and
             40 CFR 1037 Appendix D interpolate)
    <stop>   standing time at this point, s (optional)

The route starts and ends at standstill, as VECTO drives it; the EPA cruise routes start and
end at speed (`flying`), as the regulation runs them.

The driver model (the same for every controller: the gear does not change the trace):
- it accelerates towards the target at the driver's comfort limit (driver.accel_mps2), and
  never beyond what the vehicle can do at its best gear on that grade (every step of the
  trace is feasible in some gear of Vehicle.step_table, exactly);
- it brakes at driver.decel_mps2 so that it reaches every lower target where it starts and
  stands at every stop and at the end of the route;
- it loses speed on a climb beyond the vehicle's power (the trace is then what the truck can
  do), and holds the target on a descent (the brakes take what the motor cannot regenerate);
- it keeps below driver.speed_limit_kmh (a speed limiter; 0 = none) and the vehicle's top
  speed.
A step's grade is the route's at the point the step passes half-way at its start speed
(s + v0 dt / 2), so the grade of a step does not depend on the acceleration chosen for it.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import DriverConfig
from .errors import EcogearError
from .trace import Cycle

KMH = 1 / 3.6
# Candidate accelerations per refinement of the capability search (two rounds: the largest
# feasible acceleration to (hi - lo) / GRID**2).
GRID = 64
STUCK_STEPS = 600  # standing this long short of a target: the route is beyond the vehicle
ARRIVED_M = 1.0  # a stop or the end counts as reached within this distance
HEADER = {"<s>": "s", "<v>": "v", "<grad>": "grad", "<stop>": "stop"}


@dataclass(frozen=True)
class Route:
    name: str
    distance_m: np.ndarray  # row positions, increasing, from 0
    target_mps: np.ndarray  # target speed from the row on (0: a stop at the row)
    grade: np.ndarray  # rise over run at the row
    stop_s: np.ndarray  # standing time at the row
    flying: bool = False  # starts and ends at speed (the EPA cruise cycles)

    @property
    def length_m(self) -> float:
        return float(self.distance_m[-1])

    def grade_at(self, s: float | np.ndarray) -> np.ndarray:
        return np.interp(s, self.distance_m, self.grade)


def parse_route_csv(path: Path, name: str | None = None) -> Route:
    """A VECTO-format route file (see the module doc); bad rows are refused with the line."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise EcogearError(f"{path}: route file not found") from None
    except (IsADirectoryError, UnicodeDecodeError) as e:
        raise EcogearError(f"{path}: cannot read route: {e}") from None
    lines = [(i, ln) for i, ln in enumerate(text.splitlines(), start=1)
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise EcogearError(f"{path}: empty route, expected a header <s>,<v>[,<grad>][,<stop>]")
    head_no, head = lines[0]
    cols = [c.strip().lower() for c in next(csv.reader([head]))]
    col = {HEADER[c]: i for i, c in enumerate(cols) if c in HEADER}
    if "s" not in col or "v" not in col:
        raise EcogearError(f"{path}: line {head_no}: header needs <s> and <v> (VECTO distance "
                           f"cycle), got {head}")
    rows = []
    for lineno, ln in lines[1:]:
        row = next(csv.reader([ln]))
        if len(row) != len(cols):
            raise EcogearError(f"{path}: line {lineno}: {len(row)} fields, header has {len(cols)}")
        try:
            vals = {k: float(row[i]) for k, i in col.items()}
        except ValueError:
            raise EcogearError(f"{path}: line {lineno}: expected numbers, got {row}") from None
        if not all(math.isfinite(x) for x in vals.values()):
            raise EcogearError(f"{path}: line {lineno}: non-finite value (NaN or Inf)")
        if vals["v"] < 0 or vals.get("stop", 0.0) < 0:
            raise EcogearError(f"{path}: line {lineno}: negative speed or stop time")
        if abs(vals.get("grad", 0.0)) > 50:
            raise EcogearError(f"{path}: line {lineno}: grade {vals['grad']:g} % beyond +-50 %")
        if rows and vals["s"] <= rows[-1][0]:
            raise EcogearError(f"{path}: line {lineno}: distance {vals['s']:g} m does not "
                               "increase")
        if not rows and vals["s"] != 0:
            raise EcogearError(f"{path}: line {lineno}: the first row must be at 0 m, got "
                               f"{vals['s']:g}")
        rows.append((vals["s"], vals["v"], vals.get("grad", 0.0), vals.get("stop", 0.0), lineno))
    if len(rows) < 2:
        raise EcogearError(f"{path}: need at least two rows (a start and an end)")
    a = np.array([r[:4] for r in rows])
    if not (a[:-1, 1] > 0).any():
        raise EcogearError(f"{path}: every target speed is 0: the route never moves")
    return Route(name or path.stem, a[:, 0], a[:, 1] * KMH, a[:, 2] / 100.0, a[:, 3])


def is_route_file(path: Path) -> bool:
    """A .vdri file, or a CSV whose header names <s> (a route, not a time trace)."""
    if path.suffix.lower() == ".vdri":
        return True
    try:
        with path.open(encoding="utf-8-sig") as f:
            for ln in f:
                if ln.strip() and not ln.lstrip().startswith("#"):
                    return "<s>" in ln.lower()
    except (OSError, UnicodeDecodeError):
        return False
    return False


class Capability:
    """The largest acceleration a step can have and stay feasible in some gear, from the
    vehicle's own step table (feasibility is monotone in the acceleration for every gear)."""

    def __init__(self, vehicle, dt: float) -> None:
        self.vehicle, self.dt = vehicle, dt

    def feasible(self, v0: float, accel: np.ndarray, grade: float) -> np.ndarray:
        n = len(accel)
        t = self.vehicle.step_table(np.full(n, v0), accel, np.full(n, grade))
        return t.feasible.any(axis=-1)

    def limit(self, v0: float, want: float, grade: float) -> float:
        """min(want, the largest feasible acceleration) from standing or rolling at v0."""
        if self.feasible(v0, np.array([want]), grade)[0]:
            return want
        lo = -v0 / self.dt  # stopping is always possible (the brakes)
        hi = want
        for _ in range(2):
            cand = np.linspace(lo, hi, GRID)
            ok = self.feasible(v0, cand, grade)
            k = int(np.flatnonzero(ok).max()) if ok.any() else 0
            lo, hi = cand[k], cand[min(k + 1, GRID - 1)]
        return float(lo)


def _brake_bounds(v0: float, dist: np.ndarray, v_goal: np.ndarray, b: float,
                  dt: float) -> np.ndarray:
    """The largest end-of-step speed from v0 at which the car meets each lower goal (v_goal,
    `dist` ahead): braking at b after the step (which covers (v0 + v1) dt / 2) reaches it in
    time. Never below the goal's own speed: where the step itself passes the goal, ending it
    at the goal's speed is the most that can be asked of one step (the bound from braking
    after it is then lower than the goal, down to 0: a goal a metre ahead that is a little
    slower was met by standing still)."""
    c = v_goal * v_goal + 2.0 * b * dist - b * dt * v0
    root = np.sqrt((b * dt) ** 2 + 4.0 * np.maximum(c, 0.0))
    after = np.where(c <= 0, 0.0, 0.5 * (root - b * dt))
    return np.maximum(after, v_goal)


def drive(route: Route, vehicle, driver: DriverConfig, dt: float):
    """The time trace the driver model drives on `route` with `vehicle` (a Cycle)."""

    cap = Capability(vehicle, dt)
    limit = vehicle.top_speed_mps * (1 - 1e-6)
    if driver.speed_limit_kmh > 0:
        limit = min(limit, driver.speed_limit_kmh * KMH)
    acc, dec = driver.accel_mps2, driver.decel_mps2
    rows_s = route.distance_m
    is_stop = (route.target_mps == 0) | (route.stop_s > 0)
    rows_v = np.where(is_stop, 0.0, np.minimum(route.target_mps, limit))
    # Where the driver must be at or below a speed: every row's target (lower ones bind),
    # standing at every stop and, unless flying, at the end. Stops are kept in order.
    goal_s, goal_v, goal_stop = rows_s[1:].copy(), rows_v[1:].copy(), route.stop_s[1:].copy()
    stop = is_stop[1:].copy()
    if not route.flying:
        stop[-1], goal_v[-1] = True, 0.0
    done = np.zeros(len(goal_s), bool)
    moving = np.flatnonzero(~is_stop)

    def target(s: float) -> float:
        """The target of the stretch from the last row at or before s (a stop row's stretch
        takes the next moving row's)."""
        i = int(np.searchsorted(rows_s, s, side="right")) - 1
        return float(rows_v[moving[min(np.searchsorted(moving, i), len(moving) - 1)]])

    speed: list[float] = []
    grade: list[float] = []
    s = 0.0
    v = target(0.0) if route.flying else 0.0
    if route.flying and not cap.feasible(v, np.array([0.0]), float(route.grade_at(0.0)))[0]:
        raise EcogearError(f"route {route.name}: the vehicle cannot hold the start speed "
                           f"{v / KMH:.0f} km/h")
    stand = route.stop_s[0] if not route.flying else 0.0
    stuck = 0
    while True:
        if stand > 0:  # standing at a stop: its time in whole steps
            for _ in range(math.ceil(stand / dt - 1e-9)):
                speed.append(0.0)
                grade.append(float(route.grade_at(s)))
            stand = 0.0
        if route.flying and s >= route.length_m:
            break
        pending = stop & ~done
        if v == 0.0 and pending.any():
            k = int(np.flatnonzero(pending)[0])
            if goal_s[k] - s <= ARRIVED_M:  # at (or just past) the next stop: keep it
                done[k] = True
                if k == len(goal_s) - 1 and not route.flying:
                    break
                stand = goal_stop[k]
                continue
        g = float(route.grade_at(s + 0.5 * v * dt))
        v_goal = target(s)
        ahead = ~done & (goal_s > s - ARRIVED_M) & (goal_v < v + acc * dt)
        ahead &= (goal_s > s) | stop
        if ahead.any():
            v_goal = min(v_goal, float(_brake_bounds(v, goal_s[ahead] - s, goal_v[ahead], dec,
                                                     dt).min()))
        want = min(max((v_goal - v) / dt, -v / dt), acc)
        a = cap.limit(v, want, g)
        v1 = max(v + a * dt, 0.0)
        speed.append(v)
        grade.append(g)
        s += 0.5 * (v + v1) * dt
        stuck = stuck + 1 if v1 == 0.0 else 0
        if stuck > STUCK_STEPS:
            raise EcogearError(f"route {route.name}: the vehicle cannot move on at "
                               f"{s:.0f} m (grade {100 * g:.1f} %): the route is beyond it")
        v = v1
    speed.append(v)
    return Cycle(route.name, dt, np.array(speed), np.array(grade))
