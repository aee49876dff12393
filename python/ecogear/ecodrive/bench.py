"""`ecogear-bench` for an eco-drive model: the routine generated and built for the host and
every cross target, executed instructions per call on each (differenced qemu counts, per
window inside the routine too), its sizes and stack; its host timing, ctypes, PyTorch; and
the exact MPC of the same windows in Python with its stage-evaluation count (what the DP of
one window costs, beside what the network's first decision does)."""

from __future__ import annotations

import shlex
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from ..bench import native
from ..bench.run import cpu_model, cross_entry
from ..bench.windows import hex_floats
from ..codegen.generate import generate
from ..codegen.targets import CROSS, TARGETS
from ..cycles import KMH
from ..nn.manifest import read_manifest
from .artifacts import load_eco_net
from .controllers import DPController, authority_steps
from .features import inputs
from .harness import EcoCLib
from .mission import band
from .net import first_outputs
from .setup import EcoSetup

DP_WINDOWS = 40  # windows the Python DP is timed and counted on


def _stats(v: np.ndarray) -> dict:
    return {"min": float(v.min()), "median": float(np.median(v)), "mean": float(v.mean()),
            "max": float(v.max())}


def run_eco_bench(model_dir: Path, work: Path, log: Callable[[str], None] = print,
                  targets: Sequence[str] = CROSS) -> dict:
    from ..codegen.ecodrive import BENCH_WINDOWS, authority_points, pick, setup_of

    manifest = read_manifest(model_dir)
    s: EcoSetup = setup_of(manifest, model_dir)
    net = load_eco_net(model_dir, s.cfg)
    prefix = s.cfg.codegen.prefix
    command = shlex.join(["ecogear-bench", "--model", str(model_dir)])
    builds = {}
    for target in ("host", *targets):
        log(f"generate + build the eco-drive routine for {target}")
        out = work / f"eco_{TARGETS[target].key}"
        generate(model_dir, out, target, None, True, command)
        builds[target] = out / "build"
    every = authority_points(s)  # the replay's records, and the benchmark's pick of them
    windows = pick(every, BENCH_WINDOWS, 11)
    m: dict = {}
    t = native.host_timing(builds["host"] / f"{prefix}_bench")
    m["c_host"] = {"ns_per_call": t["ns_per_call"], "cold_ns_per_call": t["cold_ns_per_call"],
                   "x86_instructions_per_call": native.callgrind_per_call(
                       builds["host"] / f"{prefix}_bench")}
    # every point of every route where the routine has authority, along cruise control's
    # trajectory (its --replay records: gear, speed now, grades, limits)
    records = work / "every_window.txt"
    records.write_text("".join(f"{w[3]} {hex_floats([w[2]])} {hex_floats(w[0])} "
                               f"{hex_floats(w[1])}\n" for w in every))
    labels = [("routes", i) for i in range(len(every))]
    for target in targets:
        log(f"c_{target}: instructions per call (the benchmark's windows and all "
            f"{len(every):,} points of the routes), sizes, stack")
        m[f"c_{TARGETS[target].key}"] = cross_entry(builds[target], prefix, target,
                                                     len(windows), f"{prefix}_step",
                                                     (records, labels))
    e = s.cfg.ecodrive
    v_set = float(np.float32(e.set_speed_kmh * KMH))
    lam = float(np.float32(s.time_weight))
    lib = EcoCLib(builds["host"] / f"lib{prefix}_controller.so")
    calls = [(w[0], w[1], w[2], w[3]) for w in windows]
    t0 = time.perf_counter_ns()
    for _ in range(20):
        for g, lim, v, gear in calls:
            lib.step(g, lim, v, v_set, lam, gear)
    m["ctypes"] = {"ns_per_call": {"median": (time.perf_counter_ns() - t0) / (20 * len(calls))}}
    hi = np.stack([band(w[1], v_set, e, s.cfg.driver.decel_mps2)[0] for w in windows])
    x = inputs(np.stack([w[0] for w in windows]), hi, [w[2] for w in windows],
               np.full(len(windows), v_set), np.full(len(windows), lam),
               [w[3] for w in windows], s.vehicle.num_gears)
    torch.set_num_threads(1)
    t0 = time.perf_counter_ns()
    for row in x:
        first_outputs(net, row[None])
    m["pytorch"] = {"ns_per_call": {"median": (time.perf_counter_ns() - t0) / len(x)}}
    log(f"dp_python: the exact MPC of {DP_WINDOWS} windows, timed and counted")
    m["dp_python"] = _dp(s, lam, v_set)
    return {"machine": {"cpu": cpu_model()}, "problem": "ecodrive",
            "vehicle": s.cfg.vehicle.gear_ratios, "windows": len(windows),
            "targets": list(targets), "methods": m}


def _dp(s: EcoSetup, lam: float, v_set: float) -> dict:
    from .dp import stage_evaluations

    e = s.cfg.ecodrive
    m = s.mission(e.routes[0])
    dp = DPController(s.cfg, s.model, lam)
    dp.reset(m)
    assert dp.table is not None
    pts = np.linspace(0, m.num_steps - 1, DP_WINDOWS).astype(int)
    times, counts = [], []
    for i in pts:
        grade, limit = m.horizon(int(i), s.horizon)
        hi, lo = band(limit, v_set, e, s.cfg.driver.decel_mps2)
        n = authority_steps(hi, s.cfg)
        v0 = float(min(hi[0], max(lo[0], v_set)))
        dp.table.block(int(i))  # the tables (built once per mission) are not the window's cost
        t0 = time.perf_counter_ns()
        from .dp import solve

        solve(dp.table, int(i), v0, s.vehicle.num_gears - 1, hi[:n], lo[:n], dp.weights,
              dp.slack)
        times.append(time.perf_counter_ns() - t0)
        counts.append(stage_evaluations(dp.table, int(i), v0, hi[:n], lo[:n], dp.slack))
    return {"ns_per_call": _stats(np.array(times, float)),
            "stage_evaluations_per_window": _stats(np.array(counts, float)),
            "lattice_kmh": e.grid_kmh, "route": m.name}


def format_eco_bench(res: dict, markdown: bool = False) -> str:
    m = res["methods"]
    lines = ["| method | per call | instructions per call (whole program / inside; max over "
             "every point of the routes) | "
             "flash B | RAM + stack B |", "|---|---|---|---|---|"]
    ns = m["c_host"]["ns_per_call"]["median"]
    lines.append(f"| C, host | {ns / 1e3:.2f} µs | {m['c_host']['x86_instructions_per_call']:,.0f}"
                 " (x86) | - | - |")
    for key, e in m.items():
        if not key.startswith("c_") or key == "c_host":
            continue
        inside = e["controller_instructions_per_call"]
        top = e["every_window"]["max"] if "every_window" in e else inside["max"]
        lines.append(f"| C, {e['target'].split(',')[0]} | - | {e['instructions_per_call']:,.0f}"
                     f" / {inside['median']:,.0f} (max {top:,}) | "
                     f"{e['text_rodata_bytes']:,} | {e['ram_bytes']:,} |")
    lines.append(f"| ctypes (host C) | {m['ctypes']['ns_per_call']['median'] / 1e3:.1f} µs | - "
                 "| - | - |")
    lines.append(f"| PyTorch | {m['pytorch']['ns_per_call']['median'] / 1e3:.1f} µs | - | - | "
                 "- |")
    d = m["dp_python"]
    c = d["stage_evaluations_per_window"]
    lines.append(f"| exact MPC of a window (numba DP, {d['lattice_kmh']:g} km/h lattice) | "
                 f"{d['ns_per_call']['median'] / 1e6:.2f} ms | {c['median']:,.0f} stage "
                 f"evaluations (max {c['max']:,.0f}) | - | - |")
    return "\n".join(lines) + "\n"
