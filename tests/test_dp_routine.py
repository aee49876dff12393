"""`ecogear-codegen --controller dp`: the exact MPC as a generated routine behind the
network's API. Its self-test on the host and under qemu on every cross target; through ctypes
the same plan and objective as ecogear.solvers.dp on every window of the bundled cycles from
every gear (and, with a minimum dwell and 3 gears, every held count); in closed loop the same
gears as the Python DP; and the refusals of a routine used with another config or a model."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ecogear.codegen.targets import CROSS, TARGETS
from ecogear.config import load_config
from ecogear.cycles import CAR_CYCLES, load_cycle
from ecogear.harness import CLib
from ecogear.problem import CycleProblem, costs_from
from ecogear.solvers.dp import solve_dp
from ecogear.vehicle import Vehicle

from .conftest import generate_dp, run_cli

C_DIR = Path(__file__).parent / "c"

DWELL_TOML = ("[vehicle]\ngear_ratios = [4.2, 2.5, 1.6]\n"
              "[problem]\nmin_dwell_s = 3.0\nshift_cost_j = 800.0\n")


@pytest.fixture(scope="module")
def dwell_dp(tmp_path_factory):
    """A 3-gear vehicle with a 3 s minimum dwell: its config file and host DP routine."""
    root = tmp_path_factory.mktemp("dwell")
    cfg = root / "dwell.toml"
    cfg.write_text(DWELL_TOML)
    return cfg, generate_dp(root / "host", "host", "--config", str(cfg))


@pytest.mark.parametrize("target", ["host", *CROSS])
def test_dp_selftest_on_every_target(target, dp_builds):
    exe = dp_builds[target] / "build" / "ecogear_selftest"
    r = subprocess.run(TARGETS[target].command(str(exe)), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "96 cases" in r.stdout and "0 failures" in r.stdout
    # double precision wherever the FPU has it; float on the Cortex-M7's single-precision FPU
    assert ("(float)" if target == "cortex-m7" else "(double)") in r.stdout


def _check_windows(lib: CLib, cfg, every: int, helds: list[int]) -> int:
    """Plan and objective of the C DP against solve_dp on the float32 windows; returns the
    number of (window, gear, held) cases compared."""
    vehicle, costs = Vehicle(cfg), costs_from(cfg)
    rng = np.random.default_rng(0)
    n = 0
    for name in CAR_CYCLES:
        p = CycleProblem(load_cycle(name), vehicle, cfg.problem.horizon)
        for t in range(0, p.num_steps, every):
            w = p.window(t)
            sp, ac = w.speed_mps.astype(np.float32), w.accel_mps2.astype(np.float32)
            # every 7th window on a grade ramp within +-20 %
            gr = (np.linspace(*rng.uniform(-0.2, 0.2, 2), len(sp)).astype(np.float32)
                  if t % 7 == 0 else np.zeros(len(sp), np.float32))
            table = vehicle.step_table(sp.astype(float), ac.astype(float), gr.astype(float))
            for gear in range(vehicle.num_gears):
                for held in helds:
                    plan, obj = solve_dp(table.energy_j, table.allowed, gear, costs, held)
                    st, c_plan, c_obj = lib.dp_solve(sp, ac, gear, held, gr)
                    assert st == 0
                    assert list(c_plan) == list(plan), (name, t, gear, held)
                    assert abs(c_obj - obj) <= 1e-12 * max(1.0, abs(obj)), (name, t, c_obj, obj)
                    n += 1
    return n


def test_dp_routine_is_the_python_dp_on_every_window(dp_builds):
    lib = CLib(dp_builds["host"] / "build" / "libecogear_controller.so")
    assert lib.is_dp and lib.num_inputs == 0
    n = _check_windows(lib, load_config(), 1, [1])
    assert n == 2 * sum(len(load_cycle(c).speed_mps) - 1 for c in CAR_CYCLES)


def test_dp_routine_with_dwell_and_three_gears(dwell_dp):
    cfg_file, out = dwell_dp
    cfg = load_config(str(cfg_file))
    lib = CLib(out / "build" / "libecogear_controller.so")
    assert lib.num_gears == 3
    assert _check_windows(lib, cfg, 5, [1, 2, 3]) > 2500


def test_dp_routine_in_closed_loop_decides_as_the_python_dp(dwell_dp, tmp_path):
    """With the dwell honoured (held steps passed through PREFIX_dp_solve): every gear of
    every step the same on NEDC."""
    cfg_file, out = dwell_dp
    js = tmp_path / "e.json"
    r = run_cli("ecogear-eval", "--config", str(cfg_file), "--cycle", "nedc", "--controller",
                "dp", "--controller", "c", "--c-lib",
                str(out / "build" / "libecogear_controller.so"), "--json", str(js))
    assert r.returncode == 0, r.stderr
    ctl = json.loads(js.read_text())["cycles"]["nedc"]["controllers"]
    assert ctl["c"]["differs_from_dp"] == 0.0
    assert ctl["c"]["energy_kwh"] == ctl["dp"]["energy_kwh"]
    assert ctl["c"]["shifts"] == ctl["dp"]["shifts"]


def test_dp_routine_refuses_another_config_or_a_model(dp_builds, trained_model, tmp_path):
    so = str(dp_builds["host"] / "build" / "libecogear_controller.so")
    other = tmp_path / "van.toml"
    other.write_text("[vehicle]\nmass_kg = 2600.0\n")
    r = run_cli("ecogear-eval", "--config", str(other), "--cycle", "nedc", "--controller", "c",
                "--c-lib", so)
    assert r.returncode == 2 and "generated from another config" in r.stderr
    assert r.stderr.strip().count("\n") == 0
    r = run_cli("ecogear-eval", "--cycle", "nedc", "--controller", "c", "--c-lib", so,
                "--model", str(trained_model))
    assert r.returncode == 2 and "the generated DP MPC needs no --model" in r.stderr


def test_codegen_controller_arguments(tmp_path, trained_model):
    r = run_cli("ecogear-codegen", "--controller", "dp", "--model", str(trained_model),
                "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "--model: the DP needs no model" in r.stderr
    r = run_cli("ecogear-codegen", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "--controller nn needs --model DIR" in r.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_dp_regeneration_is_a_noop_and_follows_the_config(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[problem]\nshift_cost_j = 900.0\n")
    args = ["ecogear-codegen", "--controller", "dp", "--config", str(cfg), "--target", "host",
            "--out", str(tmp_path / "g")]
    first = run_cli(*args)
    assert first.returncode == 0 and "written" in first.stdout, first.stderr
    assert "shift cost 900.0 J" in (tmp_path / "g" / "ecogear_controller.c").read_text()
    again = run_cli(*args)
    assert again.returncode == 0 and "unchanged" in again.stdout
    cfg.write_text("[problem]\nshift_cost_j = 950.0\n")
    changed = run_cli(*args)
    assert changed.returncode == 0 and "written" in changed.stdout
    assert "shift cost 950.0 J" in (tmp_path / "g" / "ecogear_controller.c").read_text()


def test_float_dp_on_the_cortex_m7_decides_as_python_except_exact_ties(dp_builds, tmp_path):
    """Every window of the three cycles from both gears through PREFIX_dp_solve on the
    board, against solvers.dp in double precision. Measured: the objective within 3.3e-5
    relative, and 7 of 8,698 first gears differ, every one where both first gears cost the
    same in double precision to within 2.2e-16 relative (float rounding breaks the tie the
    other way)."""
    from ecogear.codegen.dp import first_gear_margin

    from .conftest import target_cc

    gen = dp_builds["cortex-m7"]
    exe = tmp_path / "dp_all"
    subprocess.run(target_cc("cortex-m7", gen) + [f"-I{gen}", str(C_DIR / "dp_all.c"),
                                                   str(gen / "build" / "libecogear_controller.a"),
                                                   "-o", str(exe)], check=True)
    cfg = load_config()
    vehicle, costs = Vehicle(cfg), costs_from(cfg)
    hx = " ".join
    records, ref = [], []
    for name in CAR_CYCLES:
        p = CycleProblem(load_cycle(name), vehicle, cfg.problem.horizon)
        for t in range(p.num_steps):
            w = p.window(t)
            sp, ac = w.speed_mps.astype(np.float32), w.accel_mps2.astype(np.float32)
            table = vehicle.step_table(sp.astype(float), ac.astype(float))
            for gear in range(vehicle.num_gears):
                plan, obj = solve_dp(table.energy_j, table.allowed, gear, costs, 1)
                ref.append((plan[0], obj, table, gear))
                records.append(f"{gear} 1 " + hx(f"{u:08x}" for a in (sp, ac, 0 * sp)
                                                 for u in a.view(np.uint32)) + "\n")
    src = tmp_path / "windows.txt"
    src.write_text("".join(records))
    with open(src) as f:
        out = subprocess.run(TARGETS["cortex-m7"].command(str(exe)), stdin=f,
                             capture_output=True, text=True, timeout=600, check=True).stdout
    rows = [line.split() for line in out.splitlines()]
    assert len(rows) == len(ref) == 8698
    differ = 0
    for row, (first, obj, table, gear) in zip(rows, ref, strict=True):
        assert row[0] == "0"
        assert abs(float(row[-1]) - obj) <= 1e-4 * max(1.0, abs(obj))
        if int(row[1]) != first:
            differ += 1
            margin = first_gear_margin(table.energy_j, table.allowed, gear, costs, 1)
            assert margin <= 1e-15, (margin, row)
    print(f"float DP on the Cortex-M7: {differ} of {len(ref)} first gears differ, all ties")


def test_dp_identity_is_the_physics_not_the_prefix_nor_the_map_name(tmp_path):
    """PREFIX_model_hash of a DP routine: the prefix, the training and the window cycles do
    not change it; a user map's contents do, its file name does not."""
    import dataclasses

    from ecogear.motor import generate_map

    base = load_config()
    same = [dataclasses.replace(base, codegen=dataclasses.replace(base.codegen, prefix="foo")),
            dataclasses.replace(base, training=dataclasses.replace(base.training, epochs=7))]
    assert {c.physics_digest() for c in same} == {base.physics_digest()}
    assert dataclasses.replace(base, problem=dataclasses.replace(
        base.problem, shift_cost_j=900.0)).physics_digest() != base.physics_digest()
    m = generate_map(base.motor)
    rows = "".join(f"{t},{w * 30 / np.pi},{p}\n"
                   for t, w, p in zip(m.torque_nm, m.speed_rad_s, m.power_w, strict=True))
    for name in ("a.csv", "b.csv"):
        (tmp_path / name).write_text("torque_nm,speed_rpm,power_w\n" + rows)
    cfgs = []
    for name in ("a.csv", "b.csv"):
        (tmp_path / f"{name}.toml").write_text(f"[motor]\nmap_csv = \"{name}\"\n")
        cfgs.append(load_config(str(tmp_path / f"{name}.toml")))
    assert cfgs[0].physics_digest() == cfgs[1].physics_digest()
    (tmp_path / "b.csv").write_text("torque_nm,speed_rpm,power_w\n" + rows + "0,100,999\n")
    assert load_config(str(tmp_path / "b.csv.toml")).physics_digest() != \
        cfgs[0].physics_digest()


@pytest.mark.slow
def test_a_renamed_dp_library_belongs_to_its_config(tmp_path):
    """Generated with --prefix foo, the DP library still belongs to the default config."""
    out = generate_dp(tmp_path / "foo", "host", "--prefix", "foo")
    r = run_cli("ecogear-eval", "--cycle", "nedc", "--controller", "c", "--c-lib",
                str(out / "build" / "libfoo_controller.so"), "--no-progress")
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_the_dwell_is_honoured_under_a_measured_preview_and_in_the_fmu(dwell_dp, tmp_path):
    """A 3-gear DP routine with a 3 s dwell: fed its own predictor's window (decay preview)
    through the harness, it decides as the Python DP on the same preview with the same held
    steps; and its FMU, which counts the held steps from the gears it is told, decides in a
    closed-loop master as the library in ecogear's loop. Neither ever shifts before the
    dwell has elapsed where the held gear is allowed."""
    from ecogear.controllers import DPController
    from ecogear.harness import CController
    from ecogear.preview import preview_from
    from ecogear.sim import simulate

    from .test_fmu import _master

    cfg_file, _ = dwell_dp
    decay = tmp_path / "decay.toml"
    decay.write_text(DWELL_TOML + "[preview]\nmodel = \"decay\"\n")
    cfg = load_config(str(decay))
    vehicle, costs = Vehicle(cfg), costs_from(cfg)
    lib = generate_dp(tmp_path / "decay_host", "host", "--config", str(decay))
    preview = preview_from(cfg, vehicle.top_speed_mps)
    p = CycleProblem(load_cycle("udds"), vehicle, cfg.problem.horizon, preview)
    ctrl = CController(lib / "build" / "libecogear_controller.so", preview)
    assert ctrl.measured
    c_run = simulate(p, ctrl, costs)
    py_run = simulate(p, DPController(costs), costs)
    assert np.array_equal(c_run.gears, py_run.gears)
    assert c_run.dwell_overrides == 0 and c_run.shifts > 10

    plain = load_config(str(cfg_file))
    out = tmp_path / "fmu"
    r = run_cli("ecogear-codegen", "--controller", "dp", "--config", str(cfg_file), "--target",
                "fmu", "--out", str(out), "--build")
    assert r.returncode == 0, r.stderr
    q = CycleProblem(load_cycle("udds"), Vehicle(plain), plain.problem.horizon)
    ref = simulate(q, CController(out / "build" / "libecogear_controller.so"),
                   costs_from(plain))
    assert ref.dwell_overrides == 0
    assert np.array_equal(_master(out / "ecogear.fmu", q), ref.gears)


@pytest.mark.slow
@pytest.mark.parametrize("preview", ["perfect", "decay"])
def test_the_ecu_task_of_a_dp_with_a_dwell_never_shifts_within_it(preview, tmp_path):
    """The example task counts how long its gear has been engaged and plans with that count
    (PREFIX_dp_solve, as the FMU): on its trace a free shift and a 4 s dwell make shifts, none
    before the dwell has passed (PREFIX_step_meas, which plans as if the gear were free, made
    one there)."""
    import re

    cfg = tmp_path / "dwell4.toml"
    cfg.write_text("[vehicle]\ngear_ratios = [4.2, 2.5, 1.6]\n[problem]\nmin_dwell_s = 4.0\n"
                   f"shift_cost_j = 0.0\n[preview]\nmodel = \"{preview}\"\n")
    out = generate_dp(tmp_path / "host", "host", "--config", str(cfg))
    r = subprocess.run([str(out / "build" / "ecogear_ecu_task")], capture_output=True,
                       text=True, timeout=60)
    m = re.search(r"(\d+) shifts \((\d+) within the dwell\)", r.stdout)
    assert r.returncode == 0 and m, r.stdout + r.stderr
    assert int(m[1]) >= 3 and int(m[2]) == 0, r.stdout
