"""ecogear-bench through its CLI on the shared trained model, and the generated projects'
`bench` CMake targets. Figures are checked for shape and consistency, never for speed."""

import json
import math
import re
import subprocess
from pathlib import Path

import pytest

from .conftest import run_cli

CROSS_METHODS = ("c_arm", "c_aarch64", "c_cortex_m7", "dp_arm", "dp_aarch64", "dp_cortex_m7")
METHODS = ("c_host", *CROSS_METHODS, "ctypes", "onnxruntime", "pytorch", "dp_c", "dp_python",
           "bonmin")


@pytest.fixture(scope="module")
def bench(trained_model, host, arm, aarch64, cortex_m7, dp_builds, tmp_path_factory):
    """The benchmark's work folder holds the session's own generations (the same inputs, so
    ecogear-bench finds them unchanged and only checks their builds) instead of rebuilding
    eight identical projects."""
    from ecogear.codegen.targets import TARGETS

    tmp = tmp_path_factory.mktemp("bench")
    work = tmp / "work"
    work.mkdir()
    for target, gen in {"host": host, "arm": arm, "aarch64": aarch64,
                        "cortex-m7": cortex_m7}.items():
        (work / f"c_{TARGETS[target].key}").symlink_to(gen, target_is_directory=True)
        (work / f"dp_{TARGETS[target].key}").symlink_to(dp_builds[target],
                                                        target_is_directory=True)
    # the gate on the committed baseline (the suite's short training has the main job's
    # network shape, and the counts do not depend on the weights)
    r = run_cli("ecogear-bench", "--model", str(trained_model), "--work", str(work),
                "--json", str(tmp / "bench.json"), "--markdown", str(tmp / "bench.md"),
                "--baseline", str(BASELINE), "--write-baseline", str(tmp / "baseline.json"))
    assert r.returncode == 0, r.stderr
    return tmp, json.loads((tmp / "bench.json").read_text()), r.stdout


BASELINE = Path(__file__).resolve().parents[1] / "benchmarks" / "baseline.json"


def test_the_gate_passes_on_the_committed_baseline_and_fails_a_moved_maximum(bench):
    """CI's gate: every routine's maximum over every window within 2 % of the committed
    baseline and its stack within budget; a maximum moved by 3 %, a budget below the stack
    and another network shape each fail with a line naming the figure."""
    from ecogear.bench.gate import violations
    from ecogear.nn.manifest import read_manifest

    tmp, res, out = bench
    assert f"within {BASELINE}" in out
    written = json.loads((tmp / "baseline.json").read_text())
    committed = json.loads(BASELINE.read_text())
    assert written["methods"].keys() == committed["methods"].keys() == set(CROSS_METHODS)
    manifest = read_manifest(res["model_dir"])
    assert violations(res, manifest, committed, "b") == []
    moved = json.loads(BASELINE.read_text())
    moved["methods"]["c_arm"]["every_window_max"] = round(
        res["methods"]["c_arm"]["every_window"]["max"] / 1.03)
    moved["methods"]["dp_cortex_m7"]["stack_budget_bytes"] = 64
    bad = violations(res, manifest, moved, "b.json")
    assert len(bad) == 2, bad
    assert bad[0].startswith("b.json: c_arm: maximum instructions per call over every window")
    assert "(+3.0" in bad[0] and "more than 2 %" in bad[0]
    assert "dp_cortex_m7: worst-case stack" in bad[1] and "budget of 64 B" in bad[1]
    other = {**committed, "shape": "horizon 8, 12 gears, hidden [64, 64], grade read"}
    assert "a baseline for horizon 8, 12 gears" in violations(res, manifest, other, "b")[0]


def test_the_gate_fails_the_cli_with_one_line_per_figure(bench, tmp_path):
    tmp, res, _ = bench
    moved = json.loads(BASELINE.read_text())
    for k in moved["methods"]:
        moved["methods"][k]["every_window_max"] *= 2
    (tmp_path / "moved.json").write_text(json.dumps(moved))
    r = run_cli("ecogear-bench", "--model", res["model_dir"], "--work", str(tmp / "work"),
                "--target", "arm", "--baseline", str(tmp_path / "moved.json"))
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    # the arm routines are measured and fail, the other targets were not measured
    assert len(lines) == 6 and all(ln.startswith("ecogear-bench: ") for ln in lines), lines
    assert sum("-50.00 %" in ln for ln in lines) == 2
    assert sum("not measured in this run" in ln for ln in lines) == 4
    r = run_cli("ecogear-bench", "--model", res["model_dir"], "--baseline",
                str(tmp_path / "none.json"))
    assert r.returncode == 2 and "none.json: baseline not found" in r.stderr


def _single_step_per_window(exe, lib, target: str, calls: int):
    """The brief's method, one exec-log line per instruction (-singlestep), split at each
    entry of ecogear_step: the reference qemu_per_window's block counting must equal."""
    import numpy as np

    from ecogear.bench import native

    lo, hi, entry = native.controller_text_range(exe, lib, "ecogear", target)
    width = 16 if target == "aarch64" else 8
    marker = f"/{entry:0{width}x}/".encode()
    per, n = [], -1
    for line in native._trace(exe, [str(calls), "--count-only"], target,
                              f"0x{lo:x}..0x{hi - 1:x}"):
        if marker in line:
            if n >= 0:
                per.append(n)
            n = 0
        n += 1
    per.append(n)
    return np.array(per)


@pytest.mark.parametrize("key", CROSS_METHODS)
def test_block_counting_equals_single_stepping(bench, key):
    """Per window inside the controller, and for whole runs (the per-call and integrity
    figures' two call counts): the same counts as the brief's single-stepping."""
    from ecogear.bench.native import qemu_instructions, qemu_per_window, single_step_count

    tmp, _, _ = bench
    target = key.split("_", 1)[1].replace("_", "-")
    build = tmp / "work" / key / "build"
    exe, lib = build / "ecogear_bench", build / "libecogear_controller.a"
    want = _single_step_per_window(exe, lib, target, 64)
    got = qemu_per_window(exe, lib, "ecogear", 64, target)
    assert list(got) == list(want)
    for args in (["16", "--count-only"], ["80", "--count-only"],
                 ["1", "--count-only", "--integrity"]):
        assert qemu_instructions(exe, args, target) == single_step_count(exe, args, target)


def test_bench_json_has_every_method(bench):
    """Every method measured on the same windows; the deterministic counts are what a second
    measurement gives; the ratios are the medians' ratios."""
    from ecogear.bench.native import callgrind_per_call, qemu_per_call

    tmp, res, _ = bench
    assert set(res["methods"]) == set(METHODS)
    assert res["windows"] == 255 and res["methods"]["bonmin"]["windows"] == 60
    host = res["methods"]["c_host"]
    work = tmp / "work"
    assert callgrind_per_call(work / "c_host" / "build" / "ecogear_bench") == \
        host["x86_instructions_per_call"]
    assert callgrind_per_call(work / "dp_host" / "build" / "ecogear_bench") == \
        res["methods"]["dp_c"]["x86_instructions_per_call"]
    # qemu's differenced count repeats to within 0.5 instruction per call (measured: equal
    # in three runs of each target; the start-up may differ by a few instructions)
    for key in CROSS_METHODS:  # (block counting: test_block_counting_equals_single_stepping)
        target = key.split("_", 1)[1].replace("_", "-")
        exe = work / key / "build" / "ecogear_bench"  # the build folders are named so
        calls = (16, 16 + res["windows"])
        assert abs(qemu_per_call(exe, target, calls)
                   - res["methods"][key]["instructions_per_call"]) <= 0.5, key
    med = {k: v["ns_per_call"]["median"] for k, v in res["methods"].items()
           if "ns_per_call" in v}
    ratios = res["ratio_to_c_host_median"]
    assert set(ratios) == set(med)
    for a in med:
        for b in med:
            assert ratios[a] / ratios[b] == pytest.approx(med[a] / med[b], rel=1e-12)
    # the cold figures are there and ordered (a timing comparison between them would flake
    # on a loaded machine: README reports their ratio from one run instead)
    cold = host["cold_ns_per_call"]
    assert 0 < cold["min"] <= cold["median"] <= cold["p99"] <= cold["max"]


def _weight_bytes(build, target: str) -> int:
    """Bytes of the network's constant arrays in the built library (nm -S)."""
    from ecogear.codegen.targets import TARGETS

    out = subprocess.run([TARGETS[target].tools + "nm", "-S", "--defined-only",
                          str(build / "libecogear_controller.a")], capture_output=True,
                         text=True, check=True).stdout
    return sum(int(p[1], 16) for p in (ln.split() for ln in out.splitlines())
               if len(p) == 4 and re.fullmatch(r"ecogear_(w\d+|b\d+|gear_bias0|w_out|b_out|"
                                               r"b_first)", p[3]))


@pytest.mark.parametrize("key", CROSS_METHODS)
def test_cross_counts_agree_and_barely_vary_across_windows(bench, key):
    _, res, _ = bench
    a = res["methods"][key]
    per_window = a["controller_instructions_per_call"]
    assert per_window["windows"] == 255
    # the differenced whole-program count (a mean over calls) adds only the benchmark loop's
    # instructions to the routine's mean (the DP's median can lie above its mean)
    assert 0 <= a["instructions_per_call"] - per_window["mean"] < 60, a
    if key.startswith("c_"):
        # no data-dependent loops: the spread comes from the shield's branches only
        # measured 0.64 % over the benchmark's windows and 0.64 % (arm), 0.41 % (aarch64),
        # 0.24 % (cortex-m7) over every window of the 3 cycles: 1.5 % leaves room for a branch
        assert per_window["max"] <= 1.015 * per_window["min"], per_window
        every = a["every_window"]
        assert every["max"] <= 1.015 * every["min"], every
        assert a["text_rodata_bytes"] <= 32 * 1024
        # the check reads every weight byte (4 bits a time: about 12 instructions a byte)
        weights = _weight_bytes(bench[0] / "work" / key / "build",
                                key.split("_", 1)[1].replace("_", "-"))
        assert 8 * weights < a["integrity_instructions_per_check"] < 16 * weights, a
    else:
        # the DP's branches depend on the window (feasibility, the minima): measured
        # 6.0 % (arm), 9.6 % (aarch64) and 8.9 % (cortex-m7) over the benchmark windows
        assert per_window["max"] <= 1.15 * per_window["min"], per_window
        assert a["text_rodata_bytes"] <= 4 * 1024  # no weights
        assert 0 < a["integrity_instructions_per_check"] < 100  # no arrays to check
    every = a["every_window"]
    assert every["windows"] == 1180 + 1800 + 1369  # nedc, wltc3b, udds: every step
    assert every["min"] <= every["median"] <= every["max"]
    assert every["max_at"]["cycle"] in ("nedc", "wltc3b", "udds")
    assert a["data_bss_bytes"] <= 1024
    assert 0 < a["max_stack_bytes"] <= 1024
    assert a["ram_bytes"] == a["data_bss_bytes"] + a["max_stack_bytes"] <= 4 * 1024


def test_bench_table_puts_the_paper_beside_ours(bench):
    tmp, res, out = bench
    md = (tmp / "bench.md").read_text()
    assert "229 / 2315 ms" in md and "0.045 / 0.053 ms" in md
    assert f"{res['methods']['c_arm']['instructions_per_call']:,.0f}" in out


def test_cmake_bench_targets(bench):
    tmp, res, _ = bench
    arm = subprocess.run(["cmake", "--build", str(tmp / "work" / "c_arm" / "build"), "--target",
                          "bench"], capture_output=True, text=True, timeout=600)
    assert arm.returncode == 0, arm.stdout + arm.stderr
    m = re.search(r"(\d+) executed instructions per call", arm.stdout)
    assert m, arm.stdout
    assert abs(int(m.group(1)) - res["methods"]["c_arm"]["instructions_per_call"]) < 30
    host = subprocess.run(["cmake", "--build", str(tmp / "work" / "c_host" / "build"),
                           "--target", "bench"], capture_output=True, text=True, timeout=600)
    assert host.returncode == 0, host.stdout + host.stderr
    assert '"ns_per_call"' in host.stdout and '"cold_ns_per_call"' in host.stdout


def test_bench_cli_errors_are_one_line(tmp_path):
    r = run_cli("ecogear-bench", "--model", str(tmp_path / "missing"))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "model folder not found" in r.stderr


def test_bench_reports_cycles_with_a_user_counter(bench, tmp_path):
    """ECOGEAR_CYCLES(): on the target a cycle counter; here clock() stands in for it, so
    the code path is compiled and run."""
    tmp, _, _ = bench
    host = tmp / "work" / "c_host"
    exe = tmp_path / "bench_cycles"
    subprocess.run(["gcc", "-std=c99", "-O2", "-fno-math-errno",
                    "-DECOGEAR_CYCLES()=clock()", f"-I{host}",
                    f"-I{host / 'runtime'}", str(host / "ecogear_bench.c"),
                    str(host / "ecogear_controller.c"), str(host / "ecogear_weights.c"),
                    "-o", str(exe)], check=True)
    out = json.loads(subprocess.run([str(exe), "--no-cold"], capture_output=True, text=True,
                                    check=True).stdout)
    assert set(out["cycles_per_call"]) == {"min", "median", "p99", "max"}
    assert "cold_ns_per_call" not in out


def test_bench_on_a_users_cycle_and_config(trained_model, tmp_path):
    """--windows takes the user's own cycle; --config must describe the model's vehicle."""
    trip = tmp_path / "trip.csv"
    trip.write_text("time_s,speed_kmh\n" + "".join(
        f"{t},{40 + 25 * math.sin(t / 15):.3f}\n" for t in range(400)))
    van = tmp_path / "van.toml"
    van.write_text("[vehicle]\nmass_kg = 2600.0\n")
    r = run_cli("ecogear-bench", "--model", str(trained_model), "--config", str(van),
                "--windows", str(trip))
    assert r.returncode == 2
    assert "vehicle.mass_kg (model 1533.0, config 2600.0)" in r.stderr.strip()
    out = tmp_path / "b.json"
    r = run_cli("ecogear-bench", "--model", str(trained_model), "--preset", "default",
                "--windows", str(trip), "--target", "arm", "--work", str(tmp_path / "w"),
                "--json", str(out))
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["window_cycles"] == [str(trip)] and res["windows"] == 256
    assert res["targets"] == ["arm"] and "c_aarch64" not in res["methods"]
    assert "256 windows from trip" in r.stdout
    # the C benchmark's windows are the trip's: every speed lies on its 15-65 km/h band
    bench_c = (tmp_path / "w" / "c_host" / "ecogear_bench.c").read_text()
    first = bench_c.split("k_speed")[1].split("{")[2].split("}")[0]
    speeds = [float(v.strip().rstrip("f")) for v in first.split(",") if v.strip()]
    assert all(15 / 3.6 - 0.01 <= s <= 65 / 3.6 + 0.01 for s in speeds), speeds
