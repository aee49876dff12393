"""Driving cycles: NEDC built from the regulation's table, the bundled time traces (WLTC 3b,
UDDS, the ARB transient) and routes along distance (the EPA Phase 2 cruise routes, regional
and long-haul truck routes), and a user's CSV trace or VECTO route. A route becomes a cycle
through the config's driver model (ecogear.route), once per vehicle.

A cycle is a speed trace sampled every dt; step k goes from speed[k] to speed[k+1] with
constant acceleration, so a cycle of duration D has D/dt steps.
"""

from __future__ import annotations

import csv
import json
import math
from importlib import resources
from pathlib import Path

import numpy as np

from .catalog import (  # noqa: F401
    BUNDLED,
    CAR_CYCLES,
    EPA_CRUISE_MPH,
    EPA_RETURN,
    ROUTE_FILES,
    ROUTES,
    TRACE_FILES,
)
from .errors import EcogearError
from .route import Route, drive, is_route_file, parse_route_csv
from .trace import Cycle

KMH = 1 / 3.6

# UN ECE Regulation No. 83, Annex 4a, Table 1: elementary urban cycle (ECE-15), 195 s.
# (operation, duration s, end speed km/h). Gear changes keep the speed constant.
_ECE15 = [
    ("idle", 11, 0), ("accel", 4, 15), ("steady", 8, 15), ("decel", 2, 10),
    ("decel, clutch disengaged", 3, 0), ("idle", 21, 0),
    ("accel", 5, 15), ("gear change", 2, 15), ("accel", 5, 32), ("steady", 24, 32),
    ("decel", 8, 10), ("decel, clutch disengaged", 3, 0), ("idle", 21, 0),
    ("accel", 5, 15), ("gear change", 2, 15), ("accel", 9, 35), ("gear change", 2, 35),
    ("accel", 8, 50), ("steady", 12, 50), ("decel", 8, 35), ("steady", 13, 35),
    ("gear change", 2, 35), ("decel", 7, 10), ("decel, clutch disengaged", 3, 0),
    ("idle", 7, 0),
]
# Annex 4a, Table 2: extra-urban cycle (EUDC), 400 s.
_EUDC = [
    ("idle", 20, 0), ("accel", 5, 15), ("gear change", 2, 15), ("accel", 9, 35),
    ("gear change", 2, 35), ("accel", 8, 50), ("gear change", 2, 50), ("accel", 13, 70),
    ("steady", 50, 70), ("decel", 8, 50), ("steady", 69, 50), ("accel", 13, 70),
    ("steady", 50, 70), ("accel", 35, 100), ("steady", 30, 100), ("accel", 20, 120),
    ("steady", 10, 120), ("decel", 16, 80), ("decel", 8, 50),
    ("decel, clutch disengaged", 10, 0), ("idle", 20, 0),
]

MPH = 0.44704  # m/s
MAX_ACCEL_MPS2 = 10.0  # beyond it a cycle (or a recorded prediction) is refused
MAX_PLAUSIBLE_MPS = 100.0  # 360 km/h: a speed_mps column above it is probably km/h
MAX_GRADE = 0.5  # rise over run (27 degrees): beyond it a cycle or a C input is refused


def window_index(steps: int, n: int, first: int = 0) -> np.ndarray:
    """(steps, n) indices of the n-sample windows starting at each of `steps` decision times,
    offset by `first` (the speeds ahead of a decision start at first = 1)."""
    return np.arange(steps)[:, None] + np.arange(first, first + n)


def _from_table(table: list[tuple[str, int, float]]) -> np.ndarray:
    v = [0.0]
    for _, dur, end in table:
        start = v[-1]
        v.extend(start + (end * KMH - start) * (i + 1) / dur for i in range(dur))
    return np.array(v)


def nedc_trace() -> np.ndarray:
    """1 Hz NEDC speed in m/s, 1181 samples (0..1180 s)."""
    ece = _from_table(_ECE15)
    eudc = _from_table(_EUDC)
    return np.concatenate([ece] + [ece[1:]] * 3 + [eudc[1:]])


def resample(time_s: np.ndarray, values: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation onto 0, dt, 2dt, ... up to the last sample (t starts at 0)."""
    t0 = time_s[0]
    n = int(math.floor((time_s[-1] - t0) / dt + 1e-9))
    grid = t0 + dt * np.arange(n + 1)
    return grid, np.interp(grid, time_s, values)


def parse_cycle_csv(path: Path, dt: float, name: str | None = None) -> Cycle:
    """User cycle: header with time_s and speed_mps or speed_kmh, optional grade."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise EcogearError(f"{path}: cycle file not found") from None
    except (IsADirectoryError, UnicodeDecodeError) as e:
        raise EcogearError(f"{path}: cannot read cycle: {e}") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows or not any(c.strip() for c in rows[0]):
        raise EcogearError(f"{path}: line 1: empty file, expected a header")
    header = [h.strip() for h in rows[0]]
    col = {h: i for i, h in enumerate(header)}
    speed_col = "speed_mps" if "speed_mps" in col else "speed_kmh" if "speed_kmh" in col else None
    if "time_s" not in col or speed_col is None:
        raise EcogearError(
            f"{path}: line 1: header needs time_s and speed_mps or speed_kmh, "
            f"got {','.join(header)}"
        )
    scale = 1.0 if speed_col == "speed_mps" else KMH
    t, v, g, lines = [], [], [], []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise EcogearError(
                f"{path}: line {lineno}: {len(row)} fields, header has {len(header)}"
            )
        try:
            ti = float(row[col["time_s"]])
            vi = float(row[col[speed_col]]) * scale
            gi = float(row[col["grade"]]) if "grade" in col else 0.0
        except ValueError:
            raise EcogearError(f"{path}: line {lineno}: expected numbers, got {row}") from None
        if not (math.isfinite(ti) and math.isfinite(vi) and math.isfinite(gi)):
            raise EcogearError(f"{path}: line {lineno}: non-finite value (NaN or Inf)")
        if vi < 0:
            raise EcogearError(f"{path}: line {lineno}: negative speed {row[col[speed_col]]}")
        if abs(gi) > MAX_GRADE:
            raise EcogearError(f"{path}: line {lineno}: grade {gi} beyond +-{MAX_GRADE} "
                               "(rise over run)")
        if t and ti <= t[-1]:
            raise EcogearError(f"{path}: line {lineno}: time {ti} does not increase")
        t.append(ti)
        v.append(vi)
        g.append(gi)
        lines.append(lineno)
    if len(t) < 2:
        raise EcogearError(f"{path}: need at least two data rows, got {len(t)}")
    if speed_col == "speed_mps" and max(v) > MAX_PLAUSIBLE_MPS:
        k = int(np.argmax(v))
        raise EcogearError(f"{path}: line {lines[k]}: speed_mps {v[k]:g} m/s "
                           f"({v[k] * 3.6:.0f} km/h) is implausible for a road vehicle; if "
                           "the column is in km/h, name it speed_kmh")
    ta = np.array(t)
    _, speed = resample(ta, np.array(v), dt)
    _, grade = resample(ta, np.array(g), dt)
    if len(speed) < 2:
        raise EcogearError(f"{path}: shorter than one step of {dt} s")
    accel = np.diff(speed) / dt
    worst = int(np.argmax(np.abs(accel)))
    if abs(accel[worst]) > MAX_ACCEL_MPS2:
        raise EcogearError(
            f"{path}: acceleration {accel[worst]:.1f} m/s^2 at t={ta[0] + worst * dt:g} s "
            f"is beyond +-{MAX_ACCEL_MPS2:g} m/s^2"
        )
    step_grade = 0.5 * (grade[1:] + grade[:-1])
    return Cycle(name or path.stem, dt, speed, step_grade)


def _data(folder: str, name: str) -> Path:
    return Path(str(resources.files("ecogear") / "data" / folder / name))


def epa_grade_profile() -> tuple[np.ndarray, np.ndarray]:
    """The Phase 2 cruise grade profile along distance (m, rise over run): NREL T3CO's 55 and
    65 mph cruise cycles sample 40 CFR 1037 Appendix IV every second at d = v t; merged, the
    samples lie 12 m apart on average (SOURCE.md: they equal the regulation's table)."""
    d, g = [], []
    for name in ("epa_ph2_55mph.csv", "epa_ph2_65mph.csv"):
        rows = list(csv.reader(_data("cycles", name).read_text(encoding="utf-8").splitlines()))
        a = np.array([[float(x) for x in r] for r in rows[1:] if r])
        d.append(a[:, 0] * a[:, 1])
        g.append(a[:, 2])
    dist, grade = np.concatenate(d), np.concatenate(g)
    order = np.argsort(dist, kind="stable")
    dist, grade = dist[order], grade[order]
    keep = np.concatenate([[True], np.diff(dist) > 1e-6])
    return dist[keep], grade[keep]


def load_route(spec: str):
    """A bundled route by name, or a route file (VECTO format)."""

    if spec in EPA_CRUISE_MPH or spec in EPA_RETURN:
        dist, grade = epa_grade_profile()
        if spec in EPA_RETURN:
            dist, grade = dist[-1] - dist[::-1], -grade[::-1]
        v = {**EPA_CRUISE_MPH, **EPA_RETURN}[spec] * MPH
        return Route(spec, dist, np.full(len(dist), v), grade, np.zeros(len(dist)), flying=True)
    if spec in ROUTE_FILES:
        return parse_route_csv(_data("routes", ROUTE_FILES[spec]), name=spec)
    return parse_route_csv(Path(spec))


_DRIVEN: dict[tuple, Cycle] = {}


def _drive(spec: str, dt: float, vehicle) -> Cycle:
    """A route driven by the config's driver model, once per vehicle and step."""

    cfg = vehicle.cfg
    key = (spec, dt, json.dumps([cfg.to_dict()[k] for k in ("vehicle", "motor", "driver")],
                                sort_keys=True), cfg.base_dir)
    if key not in _DRIVEN:
        _DRIVEN[key] = drive(load_route(spec), vehicle, cfg.driver, dt)
    return _DRIVEN[key]


def is_route(spec: str) -> bool:

    return spec in ROUTES or (spec not in BUNDLED and is_route_file(Path(spec)))


def load_cycle(spec: str, dt: float = 1.0, vehicle=None) -> Cycle:
    """A bundled cycle or route by name, or a file: a time trace (CSV) or a route along
    distance (VECTO format), which `vehicle` drives with its config's driver model."""
    if is_route(spec):
        if vehicle is None:
            raise EcogearError(f"--cycle: {spec!r} is a route: it needs a vehicle to drive it")
        return _drive(spec, dt, vehicle)
    if spec == "nedc":
        t = np.arange(len(nedc_trace()), dtype=float)
        _, v = resample(t, nedc_trace(), dt)
        return Cycle("nedc", dt, v, np.zeros(len(v) - 1))
    if spec in TRACE_FILES:
        return parse_cycle_csv(_data("cycles", TRACE_FILES[spec]), dt, name=spec)
    path = Path(spec)
    if path.suffix.lower() not in (".csv", ".vdri") and not path.exists():
        raise EcogearError(
            f"--cycle: {spec!r} is neither a bundled cycle ({', '.join(BUNDLED)}) nor a file "
            "(a CSV time trace or a VECTO .vdri route)"
        )
    return parse_cycle_csv(path, dt)
