"""`ecogear-codegen`: model.onnx + manifest.json -> C sources, self-test, benchmark, ECU task
example and a CMake project; optionally configured and built for the host or a cross target
(ecogear.codegen.targets).
It reads nothing else of the model folder (a user motor map's copy aside): the golden
logits come from ONNX Runtime on model.onnx, whose weights must match the manifest's hash.

Output replaces OUT atomically: sources are rendered into a temporary folder, swapped in,
and (with --build) built; if anything fails, the previous OUT is put back.
"""

from __future__ import annotations

import hashlib
import json
import math
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
import onnx

from .. import __version__
from ..atomic import umask
from ..bench.windows import bench_windows, sample_windows
from ..config import Config, config_from_dict
from ..cycles import BUNDLED, MAX_GRADE, load_cycle
from ..errors import EcogearError
from ..motor import SPEED_FLOOR_RAD_S
from ..nn.artifacts import load_onnx
from ..nn.controller import shielded_argmax, with_margin
from ..nn.export import weights_digest
from ..nn.features import window_features
from ..nn.model import NetSpec
from ..preview import preview_from
from ..problem import CycleProblem, costs_from
from ..resources import runtime_dir, templates_dir
from ..vehicle import LIMIT_TOL, STANDSTILL_MPS, Vehicle
from .ir import GraphIR, blocked, pad, padded, read_graph
from .targets import CROSS, TARGETS

# Self-test bound on a logit: TOL_LOGIT plus what an error of TOL_HIDDEN in every last hidden
# activation can move it, ||W_out[r]||_1 * TOL_HIDDEN (a tanh output's float32 error is
# 4.2e-7; TOL_HIDDEN leaves room for the rounding of the layers before it). So a model with
# large output weights (logits of +-22 with 3 gears) cannot fail a correct build.
TOL_LOGIT = 1e-5
TOL_HIDDEN = 2e-6
TOL_MARGIN = 1e-5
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


def _env() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates_dir())),
                              undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True, keep_trailing_newline=True)


def _context(ir: GraphIR, manifest: dict, cfg: Config, vehicle: Vehicle, model_dir: Path,
             command: str) -> dict:
    n, g = ir.horizon, ir.num_gears
    use_grade = bool(manifest["network"]["use_grade"])
    want = (3 if use_grade else 2) * n + g
    if ir.num_inputs != want:
        raise EcogearError(f"{model_dir}/model.onnx: input size {ir.num_inputs}, the manifest's "
                           f"network needs {want} ({'3' if use_grade else '2'}N+G)")
    if ir.layers[0].activation == "none" or len(ir.layers) < 2:
        raise EcogearError(f"{model_dir}/model.onnx: need at least one hidden layer")
    hidden = []
    for i, layer in enumerate(ir.layers[:-1]):
        w = layer.weight
        entry: dict[str, Any] = {"n_out": w.shape[0], "n_pad": padded(w.shape[0]),
                                 "act": layer.activation}
        if i == 0:
            # input layout: speed[N], accel[N], gear one-hot[G], then grade[N] if used
            cols = w[:, : 2 * n]
            if use_grade:
                cols = np.concatenate([cols, w[:, 2 * n + g:]], axis=1)
            gear_bias = [pad(layer.bias + w[:, 2 * n + k]) for k in range(g)]
            entry["gear_bias_text"] = [", ".join(lit(v) for v in row) for row in gear_bias]
        else:
            cols = w
            if w.shape[1] != hidden[-1]["n_pad"]:  # previous layer padded: zero input columns
                cols = np.concatenate([w, np.zeros((w.shape[0], hidden[-1]["n_pad"] - w.shape[1]),
                                                   np.float32)], axis=1)
            entry["b_text"] = lits(pad(layer.bias))
        bw = blocked(cols)
        entry.update(n_in=cols.shape[1], w_size=bw.size, w_text=lits(bw))
        hidden.append(entry)
    last = ir.layers[-1]
    last_in = hidden[-1]["n_pad"]
    w_out = np.zeros((n * g, last_in), np.float32)
    w_out[:, : last.weight.shape[1]] = last.weight
    margin = float(manifest["controller"]["shift_margin"])
    ctx = physics_context(cfg, vehicle, manifest["preview"], n, g, manifest["weights_sha256"],
                          manifest["config_sha256"], command)
    ctx.update({
        "controller": "nn", "use_grade": use_grade,
        "margin": margin, "margin_lit": lit(margin), "num_inputs": ir.num_inputs,
        "hidden": hidden, "last_in": last_in,
        "layers_desc": "x".join(str(h["n_out"]) for h in hidden) + f" {hidden[0]['act']}",
        "w_out_text": [", ".join(lit(x) for x in row) for row in w_out],
        "b_out_text": lits(last.bias),
        "b_first_text": [", ".join(lit(v) for v in with_margin(last.bias[:g], cur, margin))
                         for cur in range(g)],
        "tol_logit": format(TOL_LOGIT, "g"), "tol_hidden": format(TOL_HIDDEN, "g"),
        "tol_margin": format(TOL_MARGIN, "g"),
        "tol_rows": ", ".join(lit(TOL_LOGIT + TOL_HIDDEN * float(np.abs(row).sum()))
                              for row in last.weight),
    })
    return ctx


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
        "dt": dlit(pr.dt_s), "use_grade": False,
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


def _reference_logits(model: onnx.ModelProto, x: np.ndarray) -> np.ndarray:
    """The golden logits: ONNX Runtime on model.onnx itself (one thread), so rendering reads
    nothing but model.onnx and manifest.json. C against PyTorch is tested separately."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(model.SerializeToString(), opts,
                                providers=["CPUExecutionProvider"])
    return sess.run(["logits"], {"x": x})[0]


def _golden(model: onnx.ModelProto, spec: NetSpec, vehicle: Vehicle, problems: list, n: int,
            g: int, margin: float) -> dict:
    """Golden vectors from ONNX Runtime for the self-test."""
    sp, ac, now, last = sample_windows(problems, GOLDEN_WINDOWS, 1)
    grade = golden_grades(len(sp), n)
    # Every window with every current gear, in one batch.
    gears = np.tile(np.arange(g), len(sp))
    x = window_features(np.repeat(sp, g, 0), np.repeat(ac, g, 0), gears, spec,
                        np.repeat(grade, g, 0))
    z = _reference_logits(model, x)
    allowed = vehicle.step_table(sp[:, 0].astype(np.float64), ac[:, 0].astype(np.float64),
                                 grade[:, 0].astype(np.float64)).allowed
    z0 = with_margin(z[:, 0], gears, margin)
    cases = []
    for i, gear in enumerate(gears):
        k = i // g
        top = np.sort(z0[i])
        chosen = shielded_argmax(z0[i], allowed[k])
        cases.append({
            "speed": ", ".join(lit(v) for v in sp[k]),
            "accel": ", ".join(lit(v) for v in ac[k]),
            "grade": ", ".join(lit(v) for v in grade[k]), "flat": not grade[k].any(),
            "now": lit(now[k]), "last": lit(last[k]),
            "gear": int(gear), "expect_gear": chosen,
            "expect_status": 0 if chosen == int(np.argmax(z0[i])) else 2,
            "margin": lit(top[-1] - top[-2]), "logits": ", ".join(lit(v) for v in z[i].ravel()),
        })
    return {
        "cases": cases,
        **guard_rows(n),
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


# template -> generated file, for every controller, then per controller
FILES = {
    "controller.h.j2": "{p}_controller.h", "bench.c.j2": "{p}_bench.c",
    "ecu_task.c.j2": "{p}_ecu_task.c", "CMakeLists.txt.j2": "CMakeLists.txt",
    "count_instructions.cmake.j2": "cmake/count_instructions.cmake",
}
# qemu's MPS2-AN500 board (the bare-metal target's test programs)
BOARD_FILES = {"qemu_board.sh.j2": "cmake/qemu-mps2-an500.sh",
               "mps2_startup.c.j2": "cmake/mps2-an500-startup.c",
               "mps2.ld.j2": "cmake/mps2-an500.ld"}
CONTROLLER_FILES = {
    "nn": {"controller.c.j2": "{p}_controller.c", "weights.h.j2": "{p}_weights.h",
           "weights.c.j2": "{p}_weights.c", "selftest.c.j2": "{p}_selftest.c"},
    "dp": {"dp_controller.c.j2": "{p}_controller.c", "dp_selftest.c.j2": "{p}_selftest.c"},
}


def render_files(ctx: dict, fmu: bool = False) -> dict[str, str]:
    """Every generated file from one template context: the controller's own, the shared
    ones, one CMake toolchain file per cross target (so one generated folder builds for any
    of them), the C runtime, and with `fmu` the FMU's wrapper and modelDescription.xml."""
    env = _env()
    p = ctx["prefix"]
    files = {**FILES, **CONTROLLER_FILES[ctx["controller"]]}
    if fmu:
        from .fmu import fmu_context

        ctx = {**ctx, **fmu_context(ctx)}
        files.update({"fmu.c.j2": "fmu/{p}_fmu.c",
                      "modelDescription.xml.j2": "fmu/modelDescription.xml"})
    out = {dst.format(p=p): env.get_template(src).render(**ctx) for src, dst in files.items()}
    for name in CROSS:
        t = TARGETS[name]
        out[f"cmake/{t.toolchain}"] = env.get_template("toolchain.cmake.j2").render(**ctx, t=t)
        if t.bare_metal:  # the board the test programs run on
            for src, dst in BOARD_FILES.items():
                out[dst] = env.get_template(src).render(**ctx, t=t)
    for f in runtime_dir().glob("*.h"):
        out[f"runtime/{f.name}"] = f.read_text(encoding="utf-8")
    return out


def with_prefix(cfg: Config, prefix: str | None) -> Config:
    """cfg with codegen.prefix replaced by --prefix, if given."""
    if prefix is None:
        return cfg
    import dataclasses

    if not prefix.isidentifier() or not prefix.isascii():
        raise EcogearError(f"--prefix: not a C identifier: {prefix!r}")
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


def render(model_dir: Path, prefix: str | None, command: str,
           bench_cycles: Sequence[str] | None = None,
           fmu: bool = False) -> tuple[dict[str, str], dict]:
    """The generated files and their reuse stamp. bench_cycles: where the benchmark's
    windows come from (default: the bundled cycles)."""
    model, manifest = load_onnx(model_dir)
    cfg = with_prefix(config_from_dict(manifest["config"], f"{model_dir}/manifest.json: config",
                                       model_dir), prefix)
    ir = read_graph(model, f"{model_dir}/model.onnx")
    digest = weights_digest([(layer.weight, layer.bias) for layer in ir.layers],
                            ir.softargmax_k)
    if digest != manifest["weights_sha256"]:
        raise EcogearError(f"{model_dir}/manifest.json: weights_sha256 does not match the "
                           f"weights in model.onnx ({digest[:12]})")
    vehicle = Vehicle(cfg)
    ctx = _context(ir, manifest, cfg, vehicle, model_dir, command)
    bench_cycles = list(bench_cycles or [cfg.cycle_path(c) for c in cfg.codegen.windows])
    problems, bench_problems = golden_problems(cfg, vehicle, bench_cycles)
    net = manifest["network"]
    spec = NetSpec(net["horizon"], net["num_gears"], tuple(net["hidden"]),
                   net["softargmax_k"], net["use_grade"])
    ctx.update(_golden(model, spec, vehicle, problems, ctx["N"], ctx["G"], ctx["margin"]))
    ctx.update(bench_context(bench_problems, problems))
    p = ctx["prefix"]
    return render_files(ctx, fmu), {"prefix": p, "controller": "nn",
                               "inputs_sha256": inputs_digest(manifest, p, bench_cycles),
                               "weights_sha256": ctx["weights_hash"]}


# Left out of the reuse stamp (as acados keeps a list of fields out of its hash): the
# generator command line and the output path are provenance only, so `--out gen` and an
# absolute path, or reordered arguments, are the same generation.
NOT_HASHED = ("command", "out")


def inputs_digest(manifest: dict, prefix: str, bench_cycles: Sequence[str] = BUNDLED) -> str:
    """SHA-256 of everything the generated files depend on: the manifest (weights, config,
    preview, margin, file hashes), the prefix, the ecogear version, the templates, C runtime
    and bundled cycles (golden and benchmark windows) as shipped, and any user cycle the
    benchmark windows come from."""
    from importlib import resources

    h = hashlib.sha256()
    for c in bench_cycles:
        h.update(c.encode() + b"\0")
        if c not in BUNDLED:
            h.update(Path(c).read_bytes())
    h.update(json.dumps({"manifest": manifest, "prefix": prefix, "version": __version__},
                        sort_keys=True).encode())
    data = Path(str(resources.files("ecogear") / "data"))
    for folder in (templates_dir(), runtime_dir(), data):
        for f in sorted(folder.rglob("*")):
            if f.is_file() and not f.name.endswith((".py", ".pyc")):
                h.update(f.relative_to(folder).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def _run(cmd: list[str]) -> None:
    try:
        r = subprocess.run(cmd, capture_output=True, text=True)
    except FileNotFoundError:
        raise EcogearError(f"{cmd[0]}: not installed (see README set-up)") from None
    if r.returncode != 0:
        tail = (r.stdout + r.stderr).strip().splitlines()[-15:]
        sys.stderr.write("\n".join(tail) + "\n")
        raise EcogearError(f"build failed: {shlex.join(cmd)}")


def build(out: Path, target: str) -> None:
    bdir = out / "build"
    cmd = ["cmake", "-S", str(out), "-B", str(bdir), "-DCMAKE_BUILD_TYPE=Release"]
    t = TARGETS[target]
    if t.cross:
        cmd.append(f"-DCMAKE_TOOLCHAIN_FILE={(out / 'cmake' / t.toolchain).resolve()}")
    _run(cmd)
    _run(["cmake", "--build", str(bdir), "-j", "2"])


def _package(out: Path, target: str, prefix: str, with_binary: bool) -> None:
    if target == "fmu":
        from .fmu import package_fmu

        package_fmu(out, prefix, with_binary)


def generate(model_dir: Path | None, out: Path, target: str, prefix: str | None, do_build: bool,
             command: str, bench_cycles: Sequence[str] | None = None, controller: str = "nn",
             cfg: Config | None = None) -> dict:
    """Renders the network of model_dir (controller "nn") or the DP MPC of cfg ("dp") into
    OUT, and builds it for `target` if asked."""
    if out.exists() and not out.is_dir():
        raise EcogearError(f"--out: {out} exists and is not a folder")
    if controller == "dp":
        from .dp import render_dp

        assert cfg is not None
        files, stamp = render_dp(cfg, prefix, command, bench_cycles, target == "fmu")
    else:
        assert model_dir is not None
        files, stamp = render(model_dir, prefix, command, bench_cycles, target == "fmu")
    stamp["target"] = target
    stamp_path = out / ".ecogear-codegen.json"
    try:
        same = stamp_path.is_file() and json.loads(stamp_path.read_text()) == stamp
    except (json.JSONDecodeError, OSError):
        same = False
    if same:
        # Unchanged inputs: nothing is rewritten; --build is an incremental CMake build.
        if do_build:
            build(out, target)
            _package(out, target, stamp["prefix"], True)
        return {"unchanged": True, **stamp}
    parent = out.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    except OSError as e:
        raise EcogearError(f"{out}: cannot write: {e.strerror}") from None
    tmp.chmod(0o777 & ~umask())  # mkdtemp makes 0700; OUT gets the usual mode
    backup = None
    swapped = False
    try:
        try:
            for rel, text in files.items():
                (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                (tmp / rel).write_text(text, encoding="utf-8")
            (tmp / ".ecogear-codegen.json").write_text(json.dumps(stamp), encoding="utf-8")
        except OSError as e:
            raise EcogearError(f"{out}: cannot write the generated files: {e.strerror}") from None
        if out.exists():
            backup = parent / f".{out.name}.old"
            shutil.rmtree(backup, ignore_errors=True)
            out.rename(backup)
        tmp.rename(out)
        swapped = True
        if do_build:
            build(out, target)
        _package(out, target, stamp["prefix"], do_build)
    except BaseException:
        if swapped:
            shutil.rmtree(out, ignore_errors=True)
        if backup is not None and backup.exists():
            backup.rename(out)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if backup is not None:
        shutil.rmtree(backup, ignore_errors=True)
    return {"unchanged": False, **stamp}
