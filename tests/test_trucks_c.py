"""The generated C at 12 gears (the truck12 preset): the network (a grade model) and the DP
routine on the host, the Cortex-A15 and the bare-metal Cortex-M7: self-tests, the same
decisions as the host on the trucks' windows, the M7's memory budget, and the DP routine
against the Python DP; and a trained truck model in closed loop through the CLI."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ecogear.codegen.targets import TARGETS
from ecogear.config import load_config
from ecogear.cycles import load_cycle
from ecogear.harness import CLib
from ecogear.problem import CycleProblem, costs_from
from ecogear.solvers.dp import solve_dp
from ecogear.vehicle import Vehicle

from .conftest import ROOT, _need_cross_tools, host_and_target_lines, run_cli, target_cc

pytestmark = pytest.mark.slow
C_DIR = ROOT / "tests" / "c"
TARGETS_12 = ("host", "arm", "cortex-m7")


@pytest.fixture(scope="module")
def truck12_model(tmp_path_factory):
    """truck12 trained for 2 epochs: the sizes (and so the C's cost and memory) are the
    preset's; the decisions need not be good."""
    out = tmp_path_factory.mktemp("truck12_model")
    r = run_cli("ecogear-train", "--preset", "truck12", "--out", str(out), "--epochs", "2",
                "--no-progress")
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def truck12_gen(truck12_model, tmp_path_factory):
    """The network and the DP routine for every target of the test."""
    _need_cross_tools()
    root = tmp_path_factory.mktemp("truck12_gen")
    out = {}
    for target in TARGETS_12:
        for controller in ("nn", "dp"):
            d = root / f"{controller}_{TARGETS[target].key}"
            src = (["--model", str(truck12_model)] if controller == "nn"
                   else ["--controller", "dp", "--preset", "truck12"])
            r = run_cli("ecogear-codegen", *src, "--target", target, "--out", str(d),
                        "--build")
            assert r.returncode == 0, r.stderr
            out[controller, target] = d
    return out


def _run(target: str, exe: Path) -> subprocess.CompletedProcess:
    return subprocess.run(TARGETS[target].command(str(exe)), capture_output=True, text=True,
                          timeout=900)


@pytest.mark.parametrize("controller", ["nn", "dp"])
@pytest.mark.parametrize("target", TARGETS_12)
def test_selftests_pass_at_12_gears(truck12_gen, controller, target):
    r = _run(target, truck12_gen[controller, target] / "build" / "ecogear_selftest")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr
    assert "0 failures" in r.stdout
    assert f"{48 * 12} cases" in r.stdout  # 48 golden windows, every gear


def test_the_m7_fits_its_budget_at_12_gears(truck12_gen):
    """The 12-gear grade network on the Cortex-M7: 64 KiB of flash, 4 KiB of RAM."""
    from ecogear.bench.native import max_stack, sections

    b = truck12_gen["nn", "cortex-m7"] / "build"
    sec = sections(b / "libecogear_controller.a", "cortex-m7")
    stack = max_stack(b, "ecogear", "ecogear_step_graded")["step_path_bytes"]  # grade model
    print(f"cortex-m7, 12 gears: .text+.rodata {sec['text'] + sec['rodata']} B, "
          f".data+.bss {sec['data'] + sec['bss']} B, stack {stack} B")
    assert sec["text"] + sec["rodata"] <= 64 * 1024, sec
    assert sec["data"] + sec["bss"] + stack <= 4 * 1024, (sec, stack)
    # no libc call on bare metal, in either routine: at 8 gears and more GCC turned the
    # DP's zeroing and copying loops into memset/memcpy until they were removed
    for controller in ("nn", "dp"):
        lib = truck12_gen[controller, "cortex-m7"] / "build" / "libecogear_controller.a"
        calls = _nm(lib, "-u") - _nm(lib, "--defined-only")  # what no object of it has
        # the DP's API returns its objective as a double: one conversion, outside the solve
        assert calls <= ({"__aeabi_f2d"} if controller == "dp" else set()), (controller, calls)


@pytest.mark.parametrize("target", [t for t in TARGETS_12 if t != "host"])
def test_the_stack_at_12_gears_is_within_its_budget(truck12_gen, target):
    """The worst-case stack of both 12-gear routines on each target, from GCC's call graph,
    within the budget ecogear-bench's gate holds a routine of that many gears to (2 KiB)."""
    from ecogear.bench.gate import stack_budget
    from ecogear.bench.native import max_stack

    for controller, step in (("nn", "ecogear_step_graded"), ("dp", "ecogear_step")):
        b = truck12_gen[controller, target] / "build"
        stack = max_stack(b, "ecogear", step)["step_path_bytes"]
        print(f"{target}, 12 gears, {controller}: stack {stack} B")
        assert 0 < stack <= stack_budget(12), (controller, stack)


def _nm(lib: Path, *flags: str) -> set[str]:
    out = subprocess.run(["arm-none-eabi-nm", *flags, str(lib)], capture_output=True,
                         text=True, check=True).stdout
    return {ln.split()[-1] for ln in out.splitlines() if ln and not ln.endswith(":")}


def _truck_windows(every: int) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Every `every`-th window of truck12's training cycles, from every current gear."""
    cfg = load_config(preset="truck12")
    vehicle = Vehicle(cfg)
    rows = []
    for name in cfg.training.cycles:
        p = CycleProblem(load_cycle(name, 1.0, vehicle), vehicle, cfg.problem.horizon)
        for t in range(0, p.num_steps, every):
            w = p.window(t)
            rows += [(g, *(a.astype(np.float32) for a in (w.speed_mps, w.accel_mps2, w.grade)))
                     for g in range(vehicle.num_gears)]
    return rows


@pytest.mark.parametrize("target", ["arm", "cortex-m7"])
def test_host_and_target_decide_alike_at_12_gears(truck12_gen, target, tmp_path):
    """Status and gear of the grade network on every 4th window of the trucks' training
    cycles from all 12 gears, host against the target (the M7's float shield included)."""
    rows = _truck_windows(4)

    def hx(a: np.ndarray) -> str:
        return " ".join(f"{v:08x}" for v in a.view(np.uint32))

    path = tmp_path / "windows.txt"
    path.write_text("".join(f"{g} {hx(s)} {hx(a)} {hx(gr)}\n" for g, s, a, gr in rows))
    host, cross = truck12_gen["nn", "host"], truck12_gen["nn", target]
    h, a = tmp_path / "gears_host", tmp_path / f"gears_{target}"
    subprocess.run(["gcc", "-std=c99", "-O2", "-fno-math-errno", "-DGEARS_GRADED", f"-I{host}",
                    f"-I{host / 'runtime'}", str(C_DIR / "gears_all.c"),
                    str(host / "ecogear_controller.c"), str(host / "ecogear_weights.c"), "-o",
                    str(h)], check=True)
    subprocess.run(target_cc(target, cross) + ["-DGEARS_GRADED", f"-I{cross}",
                                               str(C_DIR / "gears_all.c"),
                                               str(cross / "build" / "libecogear_controller.a"),
                                               "-o", str(a)], check=True)
    lines_h, lines_a = host_and_target_lines(h, a, path, target)
    assert len(lines_h) == len(rows) == len(lines_a)
    differ = [i for i, (x, y) in enumerate(zip(lines_h, lines_a, strict=True)) if x != y]
    print(f"{len(rows)} windows x gears: host and {target} differ on {len(differ)}")
    assert not differ


def test_dp_routine_at_12_gears_is_the_python_dp(truck12_gen):
    """Through ctypes, the 12-gear DP routine's plan and objective are the Python DP's on
    every 8th window of the trucks' training cycles, from every gear."""
    cfg = load_config(preset="truck12")
    vehicle, costs = Vehicle(cfg), costs_from(cfg)
    lib = CLib(truck12_gen["dp", "host"] / "build" / "libecogear_controller.so")
    worst, n = 0.0, 0
    for g, s, a, gr in _truck_windows(8):
        st, plan, obj = lib.dp_solve(s, a, g, 1, gr)
        t = vehicle.step_table(s.astype(np.float64), a.astype(np.float64),
                               gr.astype(np.float64))
        want, want_obj = solve_dp(t.energy_j, t.allowed, g, costs, 1)
        assert st in (0, 2)
        assert list(plan) == list(want), (g, plan, want)
        worst = max(worst, abs(obj - want_obj) / max(1.0, abs(want_obj)))
        n += 1
    print(f"{n} windows x gears, worst relative objective error {worst:.2g}")
    assert worst < 1e-12


def test_a_trained_truck_in_closed_loop_through_the_cli(truck12_model, truck12_gen, tmp_path):
    """ecogear-eval on a route with the truck's network, its C and eco-map: the C makes the
    network's decisions, and every controller books the same driven trace."""
    lib = truck12_gen["nn", "host"] / "build" / "libecogear_controller.so"
    r = run_cli("ecogear-eval", "--preset", "truck12", "--cycle", "epa55", "--controller",
                "dp", "--controller", "eco-map", "--controller", "nn", "--controller", "c",
                "--model", str(truck12_model), "--c-lib", str(lib), "--no-progress",
                "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "r.json").read_text())["cycles"]["epa55"]["controllers"]
    assert res["c"]["shifts"] == res["nn"]["shifts"]
    assert res["c"]["energy_kwh"] == pytest.approx(res["nn"]["energy_kwh"], rel=1e-12)
    assert res["dp"]["objective_kwh"] <= res["eco-map"]["objective_kwh"]
    assert "saving_vs_eco_map_pct" in res["nn"]
    # the C's gear at every step is the network's, on the ARB transient (it shifts there;
    # on the EPA cruise a truck holds one or two gears, which counts could not tell apart)
    from ecogear.config import load_config
    from ecogear.cycles import load_cycle
    from ecogear.harness import CController
    from ecogear.nn.artifacts import load_model
    from ecogear.nn.controller import NNController
    from ecogear.problem import CycleProblem, costs_from
    from ecogear.sim import simulate
    from ecogear.vehicle import Vehicle

    cfg = load_config(preset="truck12")
    vehicle, costs = Vehicle(cfg), costs_from(cfg)
    net, manifest = load_model(truck12_model)
    p = CycleProblem(load_cycle("arb-transient", 1.0, vehicle), vehicle, cfg.problem.horizon)
    py = simulate(p, NNController(net, manifest["controller"]["shift_margin"]), costs)
    c = simulate(p, CController(lib), costs)
    assert py.shifts > 5 and np.array_equal(c.gears, py.gears)
