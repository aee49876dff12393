"""`ecogear-codegen --target fmu`: the generated routine as an FMI 2.0 co-simulation FMU
(OUT/PREFIX.fmu) for simulation tools: modelDescription.xml, the C sources (the routine, the
runtime, the FMI 2.0 headers and the wrapper fmu/PREFIX_fmu.c) and, with --build, the host's
binary compiled from them. One doStep is one decision; gears are 1-based. The gear-only
routines step in time (one doStep of the problem's step, 1 s); the eco-drive routine steps
along distance, so its doStep takes any step size: the master calls it once every step of
road (ecodrive.step_m), with the map's horizon ahead as inputs."""

from __future__ import annotations

import shutil
import subprocess
import uuid
import zipfile
from pathlib import Path

from ..errors import EcogearError
from ..resources import runtime_dir

PLATFORM = "linux64"  # FMI 2.0's name for the binaries of an x86-64 Linux host
# the FMU's own templates -> generated files (beside the routine's)
FMU_FILES = {"fmu.c.j2": "fmu/{p}_fmu.c", "modelDescription.xml.j2": "fmu/modelDescription.xml"}
ECODRIVE_FMU_FILES = {"fmu_ecodrive.c.j2": "fmu/{p}_fmu.c",
                      "modelDescription.xml.j2": "fmu/modelDescription.xml"}


def fmu_files(controller: str) -> dict[str, str]:
    return ECODRIVE_FMU_FILES if controller == "ecodrive" else FMU_FILES


def _var(name: str, vr: int, kind: str, causality: str, start: str, description: str) -> dict:
    macro = name.upper().replace("[", "_").replace("]", "")
    return {"name": name, "vr": vr, "type": kind, "causality": causality, "start": start,
            "description": description, "macro": macro}


def fmu_context(ctx: dict) -> dict:
    """The FMU's variables (value references in ModelVariables order, Reals first), GUID
    and source files, for fmu.c.j2 and modelDescription.xml.j2."""
    if ctx["controller"] == "ecodrive":
        return _ecodrive_context(ctx)
    n = ctx["N"]
    reals = []
    if ctx["measured"]:
        reals += [("speed_now_mps", "speed now, m/s"),
                  ("accel_last_mps2", "acceleration over the last step, m/s2")]
    else:
        reals += [(f"speed_mps[{k}]", f"preview: speed at the start of step {k}, m/s")
                  for k in range(1, n + 1)]
        reals += [(f"accel_mps2[{k}]", f"preview: acceleration over step {k}, m/s2")
                  for k in range(1, n + 1)]
    # every FMU takes the grade (default 0): the shield reads grade[1] on every model
    reals += [(f"grade[{k}]", f"road grade of step {k}, rise over run (the shield reads "
               "step 1's on every model)") for k in range(1, n + 1)]
    variables = [_var(name, i + 1, "Real", "input", "0.0", desc)
                 for i, (name, desc) in enumerate(reals)]
    r = len(variables)
    variables += _integers(r + 1, "gear for the next step, 1-based (kept when status < 0)",
                           "the C status: 0 OK, 1 HELD (an input out of range: current gear "
                           "kept), 2 SHIELDED, -1 ERR_ARG (current_gear out of range)")
    return {"fmu_vars": variables, "fmu_reals": variables[:r],
            # the DP under a minimum dwell counts the held steps itself
            "dwell_fmu": ctx["controller"] == "dp" and ctx["D"] > 1, **_common(ctx)}


def _integers(vr: int, next_gear: str, status: str) -> list[dict]:
    """current_gear, next_gear and status from value reference vr on (their descriptions)."""
    return [_var("current_gear", vr, "Integer", "input", "1", "gear engaged now, 1-based"),
            _var("next_gear", vr + 1, "Integer", "output", "1", next_gear),
            _var("status", vr + 2, "Integer", "output", "0", status)]


def _common(ctx: dict) -> dict:
    p = ctx["prefix"]
    sources = [f"{p}_fmu.c", f"{p}_controller.c"]
    if ctx["controller"] != "dp":
        sources.append(f"{p}_weights.c")
    return {"fmu_guid": "{" + str(uuid.uuid5(uuid.NAMESPACE_OID, ctx["weights_hash"] + p)) + "}",
            "fmu_sources": sources}


def _ecodrive_context(ctx: dict) -> dict:
    """The eco-drive routine's variables: the horizon and the scalars of PREFIX_step as Real
    inputs (the set speed and time weight start at the model's own), the target speed a Real
    output after them, then the Integers."""
    n = ctx["N"]
    reals = [(f"grade[{k}]", "0.0", f"map horizon: road grade of step {k} ahead, rise over run")
             for k in range(1, n + 1)]
    reals += [(f"limit_mps[{k}]", "0.0", f"map horizon: speed limit at the end of step {k}, "
               "m/s (0 at a stop)") for k in range(1, n + 1)]
    reals += [("speed_now_mps", "0.0", "speed now, m/s"),
              ("set_speed_mps", ctx["set_speed_start"], "the driver's set speed, m/s"),
              ("time_weight_w", ctx["time_weight_start"],
               "what a second of trip time is worth, W (the eco/time trade-off)")]
    variables = [_var(name, i + 1, "Real", "input", start, desc)
                 for i, (name, start, desc) in enumerate(reals)]
    r = len(variables)
    variables.append(_var("target_speed_mps", r + 1, "Real", "output", "0.0",
                          "the speed to reach at the end of the step, m/s (held on HELD and "
                          "ERR_INTEGRITY, kept on STANDBY and ERR_ARG)"))
    variables += _integers(r + 2, "gear for the next step, 1-based (kept on STANDBY and when "
                           "status < 0)",
                           "the C status: 0 OK, 1 HELD (an input out of range: gear kept, speed "
                           "held), 2 SHIELDED, 3 STANDBY (no authority: the driver drives), -1 "
                           "ERR_ARG (current_gear out of range), -2 ERR_INTEGRITY (the weights' "
                           "check failed)")
    return {"fmu_vars": variables, "fmu_reals": variables[:r + 1], "fmu_real_inputs": r,
            "fmu_real_start": ", ".join(f"{float(v['start'])!r}" for v in variables[:r + 1]),
            "dwell_fmu": False, **_common(ctx)}


def package_fmu(out: Path, prefix: str, with_binary: bool) -> Path:
    """OUT/PREFIX.fmu from the generated files in OUT; with the host binary if asked."""
    stage = out / "fmu" / "stage"
    shutil.rmtree(stage, ignore_errors=True)
    src = stage / "sources"
    src.mkdir(parents=True)
    shutil.copy(out / "fmu" / "modelDescription.xml", stage / "modelDescription.xml")
    for f in [out / "fmu" / f"{prefix}_fmu.c", *out.glob(f"{prefix}_controller.[ch]"),
              *out.glob(f"{prefix}_weights.[ch]"), *(out / "runtime").glob("*.h"),
              *(runtime_dir() / "fmi2").glob("*.h")]:
        shutil.copy(f, src / f.name)
    if with_binary:
        binaries = stage / "binaries" / PLATFORM
        binaries.mkdir(parents=True)
        cmd = ["cc", "-std=c99", "-O2", "-fPIC", "-shared", "-fno-math-errno", f"-I{src}",
               *sorted(str(f) for f in src.glob("*.c")), "-o", str(binaries / f"{prefix}.so"),
               "-lm"]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise EcogearError(f"FMU binary: {' '.join(cmd)} failed: {r.stderr.strip()[-300:]}")
    fmu = out / f"{prefix}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(stage.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(stage).as_posix())
    shutil.rmtree(stage)
    return fmu
