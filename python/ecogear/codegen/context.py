"""What every generated routine shares, network or DP: exact C literals, the physics and
provenance context of the templates (vehicle and motor constants, the preview and its
predictor, the DP's costs), and the windows the self-tests and the benchmark are fed."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import numpy as np

from .. import __version__
from ..bench.windows import bench_windows
from ..config import Config
from ..cycles import MAX_GRADE, load_cycle
from ..errors import EcogearError
from ..motor import SPEED_FLOOR_RAD_S
from ..preview import preview_from
from ..problem import CycleProblem, costs_from
from ..vehicle import LIMIT_TOL, STANDSTILL_MPS, Vehicle

GOLDEN_WINDOWS = 48


def lit(x: float) -> str:
    """Exact float32 C literal."""
    v = float(np.float32(x))
    if not math.isfinite(v):
        raise EcogearError(f"non-finite weight {v}")
    s = format(v, ".9g")
    if "e" not in s and "." not in s:
        s += ".0"
    return s + "f"


def lits(a: np.ndarray, per_line: int = 8, indent: str = "    ") -> str:
    flat = [lit(v) for v in np.asarray(a, dtype=np.float32).reshape(-1)]
    return "\n".join(indent + ", ".join(flat[i: i + per_line]) + ","
                     for i in range(0, len(flat), per_line))


def c_string(text: str) -> str:
    """The body of a C string literal holding `text` exactly: backslashes and quotes
    escaped, anything outside printable ASCII as an octal escape (so a path with a
    backslash, a quote or a newline in it stays one valid literal)."""
    out = []
    for ch in text:
        if ch in '\\"':
            out.append("\\" + ch)
        elif " " <= ch <= "~":
            out.append(ch)
        else:
            out.extend(f"\\{b:03o}" for b in ch.encode("utf-8"))
    return "".join(out)


def dlit(x: float) -> str:
    return repr(float(x))


def physics_context(cfg: Config, vehicle: Vehicle, preview_desc: dict, n: int, g: int,
                    weights_hash: str, config_hash: str, command: str) -> dict:
    """What every generated controller shares: provenance, sizes, the preview and its
    predictor, the vehicle and motor constants of the step model and the DP's costs."""
    v, mot, pr = cfg.vehicle, cfg.motor, cfg.problem
    costs = costs_from(cfg)
    preview = preview_from(cfg, vehicle.top_speed_mps)
    measured = {}
    if preview.measured:
        gains = preview.gains()
        measured = {"gains": ", ".join(dlit(x) for x in gains),
                    "gains_desc": {"hold": "0: constant speed",
                                   "const-accel": "1: the acceleration held",
                                   "decay": f"{cfg.preview.decay_per_s:g}^((k+1) dt)"}[
                                       preview.model]}
    return {
        "preview": preview_desc, "measured": preview.measured, **measured,
        "preview_json": c_string(json.dumps(preview_desc, sort_keys=True)),
        "version": __version__, "weights_hash": weights_hash,
        "config_hash": config_hash, "command": command,
        "prefix": cfg.codegen.prefix, "P": cfg.codegen.prefix.upper(), "N": n, "G": g,
        "dt": dlit(pr.dt_s), "use_grade": False, "calibration": False,
        "top_speed": lit(vehicle.top_speed_mps),
        # constants the Python model and the C step model share (one source: ecogear)
        "standstill": dlit(STANDSTILL_MPS), "limit_tol": dlit(LIMIT_TOL),
        "speed_floor": dlit(SPEED_FLOOR_RAD_S),
        "max_accel": lit(cfg.codegen.max_accel_mps2),  # the input guard (config)
        "delta_m": dlit(v.rotating_mass_factor * v.mass_kg), "aero": dlit(v.aero_coeff_kg_per_m),
        "road": dlit(v.mass_kg * v.gravity_mps2 * v.rolling_resistance),
        "mg": dlit(v.mass_kg * v.gravity_mps2), "rolling": dlit(v.rolling_resistance),
        "max_grade": lit(MAX_GRADE)[:-1],
        "wheel_r": dlit(v.wheel_radius_m), "eta": dlit(v.transmission_efficiency),
        "w_max": dlit(vehicle.motor.max_speed), "t_peak": dlit(mot.peak_torque_nm),
        "p_peak": dlit(mot.peak_power_w),
        "ratios_real": ", ".join(f"ER({dlit(r)})" for r in vehicle.ratios),
        # the exact MPC in C (dp_controller.c.j2): motor polynomial and costs
        "rho_grid": [[f"ER({dlit(x)})" for x in row] for row in vehicle.motor.poly.rho],
        "torque_scale": dlit(vehicle.motor.poly.torque_scale),
        "speed_scale": dlit(vehicle.motor.poly.speed_scale),
        "shift_cost": dlit(costs.shift_cost_j), "dwell": costs.dwell_steps,
        "D": max(costs.dwell_steps, 1),
    }


def golden_grades(count: int, n: int) -> np.ndarray:
    """Every other golden window on a climb or descent (a grade ramp within +-25 %), so the
    grade checks and the grade's effect are tested; the rest flat."""
    rng = np.random.default_rng(3)
    grade = np.zeros((count, n), np.float32)
    ramp = rng.uniform(-0.25, 0.25, (count, 2)).astype(np.float32)
    grade[1::2] = np.linspace(ramp[1::2, 0], ramp[1::2, 1], n, axis=1)
    return grade


def guard_rows(n: int) -> dict:
    """The self-tests' bad inputs: a NaN last step and a grade just beyond the limit."""
    return {"nan_row": ", ".join(["0.0f"] * (n - 1) + ["(float)NAN"]),
            "steep_row": ", ".join(["0.0f"] * (n - 1) + [lit(np.nextafter(np.float32(MAX_GRADE),
                                                                        np.float32(1)))])}


def bench_context(bench_problems: list, problems: list) -> dict:
    """The benchmark's windows and the ECU task example's trace (the first ECE-15 elementary
    cycle, 195 s, of the first problem)."""
    bs, ba, bg = bench_windows(bench_problems)
    return {
        "window_gears": ", ".join(str(k) for k in bg),
        "windows": [{"speed": ", ".join(lit(v) for v in bs[k]),
                     "accel": ", ".join(lit(v) for v in ba[k])} for k in range(len(bs))],
        "ecu_trace": ", ".join(lit(v) for v in problems[0].cycle.speed_mps[:196]),
    }


def with_prefix(cfg: Config, prefix: str | None) -> Config:
    """cfg with codegen.prefix replaced by --prefix, if given."""
    if prefix is None:
        return cfg
    import dataclasses

    from ..config import prefix_problem

    if (why := prefix_problem(prefix)) is not None:
        raise EcogearError(f"--prefix: {why}")
    return dataclasses.replace(cfg, codegen=dataclasses.replace(cfg.codegen, prefix=prefix))


def golden_problems(cfg: Config, vehicle: Vehicle,
                    bench_cycles: Sequence[str]) -> tuple[list, list]:
    """The config's window cycles (codegen.windows) as the routine will see them, for the
    golden windows: from its own predictor for a measured-signals preview, else the true
    windows (any window is a valid input); and the benchmark's cycles."""
    preview = preview_from(cfg, vehicle.top_speed_mps)
    dt = cfg.problem.dt_s
    problems = [CycleProblem(load_cycle(cfg.cycle_path(c), dt, vehicle), vehicle,
                             cfg.problem.horizon, preview if preview.measured else None)
                for c in cfg.codegen.windows]
    bench = [CycleProblem(load_cycle(c, dt, vehicle), vehicle, cfg.problem.horizon)
             for c in bench_cycles]
    return problems, bench


