"""The eco-drive network's routine: model.onnx + manifest.json -> the template context (the
same blocked layers as the gear-only network's, codegen.nn.layers_context), the shield's step
model constants, and the self-test's golden vectors: ONNX Runtime's outputs on horizons of the
config's routes along cruise control's trajectory, the decisions from the Python shield
(ecogear.ecodrive.decide.decision)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import Config
from ..cycles import KMH, MAX_GRADE
from ..ecodrive.artifacts import check_speed_output
from ..ecodrive.decide import decision
from ..ecodrive.features import HOLD_EPS, SLACK_KMH, TIME_UNIT_W, end_speeds, inputs
from ..ecodrive.mission import band
from ..ecodrive.physics import NEWTON_STEPS, ReachTerms
from ..ecodrive.setup import EcoSetup
from ..ecodrive.sim import TOL_MPS, simulate
from ..motor import SPEED_FLOOR_RAD_S
from ..nn.manifest import MOTOR_MAP, read_manifest
from ..solvers.ecomap import EcoMapParams, EcoMapTable
from ..vehicle import LIMIT_TOL, STANDSTILL_MPS, Vehicle
from .calibration import cal_stamp
from .context import c_string, dlit, lit
from .integrity import integrity_context
from .nn import TOL_MARGIN, layers_context, load_network, model_config
from .output import inputs_digest
from .templates import render_files

GOLDEN_WINDOWS = 48
BENCH_WINDOWS = 255
ECU_POINTS = 120
TOL_SPEED = 1e-3  # m/s: the target speed C against Python
MAX_TIME_WEIGHT_W = 1.0e6


def _reference(model, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ONNX Runtime's logits (B, N, G) and continuous outputs (B, N, 1), one thread."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(model.SerializeToString(), opts,
                                providers=["CPUExecutionProvider"])
    logits, u = sess.run(["logits", "u"], {"x": x})
    return logits, u


def authority_points(s: EcoSetup) -> list[tuple]:
    """Every horizon along cruise control's trajectory on the config's routes where the
    routine has authority: (grade, limit, speed, gear), in route order."""
    from ..ecodrive.cruise import CruiseControl

    k = s.horizon
    out = []
    for spec in s.cfg.ecodrive.routes:
        m = s.mission(spec)
        r = simulate(m, CruiseControl(s.driver()), s.cfg, s.model, s.driver())
        gears = np.concatenate([[r.gears[0]], r.gears[:-1]])
        for i in np.flatnonzero(r.engaged):
            grade, limit = m.horizon(int(i), k)
            out.append((grade, limit, float(np.float32(r.speeds[i])), int(gears[i])))
    return out


def pick(points: list[tuple], count: int, seed: int) -> list[tuple]:
    """`count` of the points, spread over them at random (seeded), in route order."""
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(len(points), size=min(count, len(points)), replace=False))
    return [points[int(i)] for i in chosen]


def _golden(model, s: EcoSetup, ctx: dict, time_w: float,
            points: list[tuple]) -> list[dict]:
    e, g = s.cfg.ecodrive, s.vehicle.num_gears
    rng = np.random.default_rng(7)
    cases = []
    for grade, limit, v0, gear in pick(points, GOLDEN_WINDOWS, 3):
        w = s.vehicle.motor_speed(np.array(v0))
        ok = np.flatnonzero(w <= s.vehicle.motor.max_speed)
        other = int(rng.choice(ok[ok != gear])) if (ok != gear).any() else gear
        for cur in dict.fromkeys((gear, other)):
            cases.append((grade, limit, v0, cur))
    v_set = np.float32(e.set_speed_kmh * KMH)
    x = inputs(np.stack([c[0] for c in cases]),
               np.stack([band(c[1], v_set, e, s.cfg.driver.decel_mps2)[0] for c in cases]),
               [c[2] for c in cases], np.full(len(cases), v_set), np.full(len(cases), time_w),
               [c[3] for c in cases], g)
    logits, u = _reference(model, x)
    tol_y = float(ctx["tol_rows"].split(", ")[g][:-1])
    slack = np.float32(SLACK_KMH * KMH)
    out = []
    for i, (grade, limit, v0, cur) in enumerate(cases):
        hi, lo = band(limit, v_set, e, s.cfg.driver.decel_mps2)
        y = u[i, 0, 0]
        first = np.concatenate([logits[i, 0], [y]])
        want = float(end_speeds(y, hi[0], lo[0], v0))
        # the raw output's bound through the band (a shifted sigmoid: slope <= 1/4), plus the
        # tanh's error (4.2e-7) through the hold mapping (ds/dt <= (1 - eps) / (2 eps))
        amp = (1.0 - HOLD_EPS) / (2.0 * HOLD_EPS)
        speed_tol = float(((hi[0] - lo[0]) + slack) * (0.25 * tol_y + 4.2e-7 * amp + 1e-6)
                          + 1e-6)
        d = decision(s.model, first, float(hi[0]), float(lo[0]), v0, float(grade[0]))
        c_lo, c_hi = (float(v) for v in s.model.comfort_range(v0))
        bounds = [float(lo[0]), float(hi[0]), c_lo, c_hi]
        near = d.margin < TOL_MARGIN or min(abs(want - b) for b in bounds) < TOL_SPEED \
            or abs(d.speed - want) < 10 * TOL_MPS and d.speed != want
        out.append({"grade": ", ".join(lit(v) for v in grade),
                    "limit": ", ".join(lit(v) for v in limit), "now": lit(v0),
                    "set_speed": lit(v_set), "time_weight": lit(time_w), "gear": cur,
                    "expect_gear": d.gear, "expect_status": d.status, "near": int(near),
                    "expect_speed": lit(d.speed),
                    "first": ", ".join(lit(v) for v in np.append(logits[i, 0], want)),
                    "speed_tol": lit(speed_tol)})
    return out


def _bench(points: list[tuple]) -> dict:
    st = pick(points, BENCH_WINDOWS, 11)
    return {"windows": [{"grade": ", ".join(lit(v) for v in w[0]),
                         "limit": ", ".join(lit(v) for v in w[1])} for w in st],
            "window_speeds": ", ".join(lit(w[2]) for w in st),
            "window_gears": ", ".join(str(w[3]) for w in st),
            "bench_desc": "along cruise control's trajectory on the config's routes (each with "
                          "its gear)",
            "bench_calls": "ecodrive_bench_windows.c.j2", "bench_step": "ecodrive_bench_step.c.j2",
            "bench_count": "ecodrive_bench_count.c.j2",
            "bench_replay": "ecodrive_bench_replay.c.j2"}


def _ecu(s: EcoSetup) -> dict:
    m = s.mission(s.cfg.ecodrive.routes[0])
    k = s.horizon
    grade, limit = m.horizon(0, ECU_POINTS + k)
    _, lim_pts = m.horizon(0, ECU_POINTS + k + 1)
    lim_pts = np.concatenate([[m.limit[0]], lim_pts[:-1]]).astype(np.float32)
    return {"ecu_points": ECU_POINTS, "ecu_route": m.name, "ecu_start": lit(m.start_speed
                                                                                or 0.0),
            "ecu_grade": ", ".join(lit(v) for v in grade),
            "ecu_limit": ", ".join(lit(v) for v in lim_pts[: ECU_POINTS + k])}


def setup_of(manifest: dict, model_dir: Path, cfg: Config | None = None) -> EcoSetup:
    """The eco-drive setup a model folder was trained with: its config (or `cfg`, the same
    with --prefix) and the eco-map calibration it recorded."""
    from ..config import config_from_dict
    from ..ecodrive.physics import DistanceModel

    if cfg is None:
        cfg = config_from_dict(manifest["config"], f"{model_dir}/manifest.json: config",
                               model_dir)
    vehicle = Vehicle(cfg)
    return EcoSetup(cfg, vehicle, DistanceModel(vehicle, cfg.ecodrive.step_m),
                    EcoMapParams(**manifest["problem"]["eco_map"]), EcoMapTable(vehicle))


def _key(manifest: dict, cfg: Config) -> dict:
    # the routine's golden and benchmark horizons come from the config's routes (in the
    # manifest), never from benchmark cycles
    p = cfg.codegen.prefix
    return {"prefix": p, "controller": "ecodrive", "inputs_sha256": inputs_digest(manifest, p, [])}


def render_key(model_dir: Path, prefix: str | None,
               bench_cycles: Sequence[str] | None = None) -> dict:
    """The stamp's inputs part of render_ecodrive's generation, from the manifest alone."""
    manifest = read_manifest(model_dir, only=("model.onnx", MOTOR_MAP))
    return _key(manifest, model_config(model_dir, manifest, prefix))


def render_ecodrive(model_dir: Path, prefix: str | None, command: str,
                    bench_cycles: Sequence[str] | None = None, formats: Sequence[str] = (),
                    calibration: bool = False) -> tuple[dict[str, str], dict]:
    """The eco-drive routine's files and the reuse stamp's derived part (render_key: its
    inputs part)."""
    from ..errors import EcogearError

    model, manifest, cfg, ir = load_network(model_dir, prefix)
    check_speed_output(model_dir, manifest)
    if ir.continuous != 1:
        raise EcogearError(f"{model_dir}/model.onnx: an eco-drive network has one continuous "
                           f"output per step (the end speed), this one has {ir.continuous}")
    problem = manifest["problem"]
    s = setup_of(manifest, model_dir, cfg)
    vehicle, e = s.vehicle, cfg.ecodrive
    n, g = ir.horizon, ir.num_gears
    layout = manifest["input"]["layout"]
    v, mot = cfg.vehicle, cfg.motor
    time_w = float(problem["time_weight_w"])
    reach = ReachTerms.of(vehicle, e.step_m)
    ctx = {
        "controller": "ecodrive", "version": __version__, "command": command,
        "weights_hash": manifest["weights_sha256"], "config_hash": manifest["config_sha256"],
        "prefix": cfg.codegen.prefix, "P": cfg.codegen.prefix.upper(), "N": n, "G": g,
        "num_inputs": ir.num_inputs, "calibration": calibration, "use_grade": True,
        "measured": False, "preview": {"model": "map"}, "dt": dlit(e.step_m),
        "problem_json": c_string(json.dumps(problem, sort_keys=True)),
        "step_m": format(e.step_m, "g"), "step_m_lit": lit(e.step_m),
        "top_speed": lit(vehicle.top_speed_mps), "max_grade": lit(MAX_GRADE)[:-1],
        "max_time_w": lit(MAX_TIME_WEIGHT_W), "v_min_lit": lit(e.min_speed_kmh * KMH),
        "v_min_kmh": format(e.min_speed_kmh, "g"), "over_kmh": format(e.over_kmh, "g"),
        "under_kmh": format(e.under_kmh, "g"), "over_mps": lit(e.over_kmh * KMH),
        "under_mps": lit(e.under_kmh * KMH), "margin_zero": lit(0.0),
        "brake_lit": lit(2.0 * cfg.driver.decel_mps2 * e.step_m),
        "slack_mps": lit(SLACK_KMH * KMH), "hold_lo": lit(HOLD_EPS),
        "hold_hi": lit(np.float32(1.0) - np.float32(HOLD_EPS)),
        "time_unit_inv": lit(1.0 / TIME_UNIT_W),
        "accel": format(cfg.driver.accel_mps2, "g"), "decel": format(cfg.driver.decel_mps2, "g"),
        "clip_tol": dlit(TOL_MPS), "tol_margin": format(TOL_MARGIN, "g"),
        "tol_speed": format(TOL_SPEED, "g"), "newton_steps": NEWTON_STEPS,
        "steep": lit(np.nextafter(np.float32(MAX_GRADE), np.float32(1))),
        # the shield's step model (ecogear.ecodrive.physics), the constants as Python's
        "two_ds": dlit(2.0 * e.step_m), "accel_max": dlit(cfg.driver.accel_mps2),
        "decel_max": dlit(cfg.driver.decel_mps2),
        "delta_m": dlit(v.rotating_mass_factor * v.mass_kg), "aero": dlit(v.aero_coeff_kg_per_m),
        "mg": dlit(v.mass_kg * v.gravity_mps2), "rolling": dlit(v.rolling_resistance),
        "wheel_r": dlit(v.wheel_radius_m), "eta": dlit(v.transmission_efficiency),
        "w_max": dlit(vehicle.motor.max_speed), "t_peak": dlit(mot.peak_torque_nm),
        "p_peak": dlit(mot.peak_power_w), "speed_floor": dlit(SPEED_FLOOR_RAD_S),
        "standstill": dlit(STANDSTILL_MPS), "limit_tol": dlit(LIMIT_TOL),
        "reach": {f.name: dlit(getattr(reach, f.name)) for f in dataclasses.fields(reach)},
        "ratios_real": ", ".join(f"ER({dlit(r)})" for r in vehicle.ratios),
        "set_speed_lit": lit(e.set_speed_kmh * KMH), "time_weight_lit": lit(time_w),
        # the FMU's start values (float32's, as the routine reads them)
        "set_speed_start": repr(float(np.float32(e.set_speed_kmh * KMH))),
        "time_weight_start": repr(float(np.float32(time_w))),
        "has_b_first": False,
    }
    ctx.update(layers_context(ir, layout, f"{model_dir}/model.onnx", rows=g + 1))
    ctx.update(integrity_context(ctx))  # the weights file's CRC, PREFIX_integrity's arrays
    points = authority_points(s)  # cruise control on every route, once
    ctx["cases"] = _golden(model, s, ctx, time_w, points)
    ctx.update(_bench(points))
    ctx.update(_ecu(s))
    stamp = {"weights_sha256": ctx["weights_hash"]}
    stamp |= cal_stamp(ctx)  # the A2L's limits: narrowed, never widened
    if "a2l" in formats:  # the measurement's limits, from the routine (ecu_meas, --a2l)
        top = float(np.float32(vehicle.top_speed_mps))
        stamp["meas_upper"] = {"target_speed": top, "asked_speed": top, "band_hi": top,
                               "band_lo": top, "next_gear": g - 1, "allowed": 2 ** g - 1}
    return render_files(ctx, formats), stamp

