"""One benchmark run: generate and build both routines (the network and the exact DP MPC)
for the host and every cross target, then measure every method on this machine and the same
windows (see ecogear.bench.native and ecogear.bench.methods)."""

from __future__ import annotations

import os
import platform
import shlex
from collections.abc import Callable, Sequence
from pathlib import Path

import casadi
import numpy as np

from ..codegen.generate import generate
from ..codegen.targets import CROSS, TARGETS
from ..config import Config, config_from_dict
from ..cycles import load_cycle
from ..nn.artifacts import load_net
from ..nn.features import window_features
from ..nn.manifest import check_matches, read_manifest
from ..paper import bench_figures
from ..problem import CycleProblem, costs_from
from ..vehicle import Vehicle
from . import methods, native
from .windows import bench_windows, every_window


def cpu_model() -> str:
    """The CPU's model name, for the record of where a figure was measured."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def every_window_entry(build: Path, prefix: str, target: str, step: str, records: Path,
                       labels: list[tuple[str, int]]) -> dict:
    """The routine's instructions on every record of `records` (the benchmark's --replay):
    their minimum, median and maximum, and where the maximum is."""
    per = native.qemu_per_window(build / f"{prefix}_bench", build / f"lib{prefix}_controller.a",
                                 prefix, len(labels), target, ["--count-only", "--replay"],
                                 records, step)
    worst = int(np.argmax(per))
    return {"windows": len(labels), "cycles": list(dict.fromkeys(c for c, _ in labels)),
            "min": int(per.min()), "median": float(np.median(per)), "max": int(per.max()),
            "max_at": {"cycle": labels[worst][0], "step": labels[worst][1]}}


def cross_entry(build: Path, prefix: str, target: str, windows: int, step: str,
                every: tuple[Path, list[tuple[str, int]]] | None = None) -> dict:
    """One routine on one cross target: executed instructions per call (whole benchmark
    program, differenced), per window inside the controller (the benchmark's, and with
    `every` = (records, labels) every window of whole cycles), section sizes and stack."""
    t = TARGETS[target]
    lib = build / f"lib{prefix}_controller.a"
    per_window = native.qemu_per_window(build / f"{prefix}_bench", lib, prefix, windows, target,
                                        step=step)
    sections = native.sections(lib, target)
    stack = native.max_stack(build, prefix, step)
    return {
        # differenced over exactly one pass of the windows: the mean over all of them
        "instructions_per_call": native.qemu_per_call(build / f"{prefix}_bench", target,
                                                      (16, 16 + windows)),
        "controller_instructions_per_call": {
            "min": int(per_window.min()), "median": float(np.median(per_window)),
            "mean": float(per_window.mean()), "max": int(per_window.max()),
            "windows": int(len(per_window))},
        "sections_bytes": sections,
        "integrity_instructions_per_check": native.qemu_integrity_per_check(
            build / f"{prefix}_bench", target),
        "text_rodata_bytes": sections["text"] + sections["rodata"],
        "data_bss_bytes": sections["data"] + sections["bss"],
        "max_stack_bytes": stack["step_path_bytes"], "stack_frames": stack["frames"],
        "target": t.description, "emulator": " ".join(t.emulator),
        "ram_bytes": sections["data"] + sections["bss"] + stack["step_path_bytes"],
        "compiler": f"{t.cc}, -O2 {t.flags}",
        **({"every_window": every_window_entry(build, prefix, target, step, *every)}
           if every else {})}


def run_bench(model_dir: Path, work: Path, log: Callable[[str], None] = print,
              counts: dict[str, int] | None = None, windows: Sequence[str] | None = None,
              cfg: Config | None = None, targets: Sequence[str] = CROSS) -> dict:
    """windows: the cycles the benchmark windows come from (default: codegen.windows);
    cfg: a config the model must belong to (else the manifest's); targets: the cross
    targets both routines (network and DP) are measured on."""
    n = {"ctypes": 20000, "onnxruntime": 5000, "pytorch": 3000, "dp_python": 1000,
         "bonmin": 60, **(counts or {})}
    # a damaged folder fails here, before any build: every file's hash, then model.pt's
    # contents (a file rehashed after damage has a valid hash)
    manifest = read_manifest(model_dir)
    net = load_net(model_dir)
    model_cfg = config_from_dict(manifest["config"], f"{model_dir}/manifest.json: config",
                                 model_dir)
    if cfg is not None:
        check_matches(model_dir, manifest, cfg)
    cfg = model_cfg  # the generated C is the model's; the DP and Bonmin solve its problem
    prefix = cfg.codegen.prefix
    vehicle, costs = Vehicle(cfg), costs_from(cfg)
    windows = list(windows or [cfg.cycle_path(c) for c in cfg.codegen.windows])
    problems = [CycleProblem(load_cycle(c, cfg.problem.dt_s, vehicle), vehicle,
                             cfg.problem.horizon) for c in windows]
    speed, accel, gears = bench_windows(problems)

    command = shlex.join(["ecogear-bench", "--model", str(model_dir)])
    builds: dict[tuple[str, str], Path] = {}
    for controller in ("nn", "dp"):
        for target in ("host", *targets):
            log(f"generate + build {controller} for {target}")
            key = TARGETS[target].key
            out = work / (f"c_{key}" if controller == "nn" else f"dp_{key}")
            generate(model_dir, out, target, None, True, command, windows, controller, cfg)
            builds[controller, target] = out / "build"
    host = builds["nn", "host"]

    use_grade = bool(manifest["network"]["use_grade"])
    step = native.step_symbol(prefix, use_grade)
    # every window of every cycle the model belongs to, and of the benchmark's cycles
    every_names = list(dict.fromkeys([cfg.cycle_path(c) for c in (*cfg.training.cycles,
                                                                   cfg.training.validation_cycle)]
                                     + windows))
    # one closed loop of the exact MPC per cycle gives the records' gears; the network reads
    # the grades if it is a grade model, the DP's benchmark is on a flat road
    flat, graded, labels = every_window(cfg, vehicle, every_names)
    by_grade = {}
    for g, text in ((False, flat), (True, graded)):
        path = work / f"every_window{'_graded' if g else ''}.txt"
        path.write_text(text)
        by_grade[g] = (path, labels)
    every = {"nn": by_grade[use_grade], "dp": by_grade[False]}
    every_cycles = list(dict.fromkeys(c for c, _ in every["nn"][1]))
    res: dict = {"machine": {"cpu": cpu_model(), "platform": platform.platform(),
                             "python": platform.python_version(), "casadi": casadi.__version__,
                             "cores": os.cpu_count()},
                 "model_dir": str(model_dir), "weights_sha256": manifest["weights_sha256"],
                 "windows": int(len(speed)), "window_cycles": windows,
                 "targets": list(targets), "every_window_cycles": every_cycles,
                 "every_window_records": len(every["nn"][1]), "methods": {}}
    m = res["methods"]
    log("c_host: generated benchmark (warm, cold) and callgrind")
    t = native.host_timing(host / f"{prefix}_bench")
    m["c_host"] = {"ns_per_call": t["ns_per_call"], "cold_ns_per_call": t["cold_ns_per_call"],
                   "batch": t["batch"], "batches": t["batches"], "cold_calls": t["cold_calls"],
                   "compiler": f"gcc {t['compiler']}", "flags": t["flags"],
                   "x86_instructions_per_call": native.callgrind_per_call(
                       host / f"{prefix}_bench")}
    res["machine"]["cpu_seen_by_c"] = t["cpu"]
    log("dp_c: the exact MPC routine (vehicle table + DP), host timing and callgrind")
    dp_host = builds["dp", "host"]
    t = native.host_timing(dp_host / f"{prefix}_bench")
    m["dp_c"] = {"ns_per_call": t["ns_per_call"], "cold_ns_per_call": t["cold_ns_per_call"],
                 "batch": t["batch"], "batches": t["batches"],
                 "x86_instructions_per_call": native.callgrind_per_call(
                     dp_host / f"{prefix}_bench")}
    for target in targets:
        log(f"c_{target}, dp_{target}: instructions per call under "
            f"{' '.join(TARGETS[target].emulator)} (the benchmark's windows and every window "
            f"of {', '.join(every_cycles)}), sizes, stack")
        key = TARGETS[target].key
        m[f"c_{key}"] = cross_entry(builds["nn", target], prefix, target, len(speed), step,
                                    every["nn"])
        m[f"dp_{key}"] = cross_entry(builds["dp", target], prefix, target, len(speed),
                                     f"{prefix}_step", every["dp"])

    x = window_features(speed, accel, gears, net.spec)
    log(f"ctypes ({n['ctypes']} calls)")
    m["ctypes"] = methods.bench_ctypes(host / f"lib{prefix}_controller.so", speed, accel, gears,
                                       n["ctypes"])
    log(f"onnxruntime ({n['onnxruntime']} calls)")
    m["onnxruntime"] = methods.bench_onnxruntime(model_dir, x, n["onnxruntime"])
    log(f"pytorch ({n['pytorch']} calls)")
    m["pytorch"] = methods.bench_pytorch(net, x, n["pytorch"])
    log(f"dp_python ({n['dp_python']} windows)")
    m["dp_python"] = methods.bench_dp(vehicle, costs, speed, accel, gears, n["dp_python"])
    log(f"bonmin ({n['bonmin']} windows)")
    m["bonmin"] = methods.bench_bonmin(vehicle, costs, speed, accel, gears, n["bonmin"])

    base = m["c_host"]["ns_per_call"]["median"]
    res["ratio_to_c_host_median"] = {k: v["ns_per_call"]["median"] / base
                                     for k, v in m.items() if "ns_per_call" in v}
    res["paper"] = bench_figures()
    return res
