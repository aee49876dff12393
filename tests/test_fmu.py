"""`ecogear-codegen --target fmu`: the FMI 2.0 co-simulation FMU passes `fmpy validate`,
reproduces the host library's decisions (through ctypes) over every window of the three
bundled cycles from both gears, rebuilds from its own sources with fmpy's compile to the same
decisions, and answers bad inputs with the C status, not a crash of the importer."""

import shutil
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.build import build_platform_binary
from fmpy.validation import validate_fmu

from ecogear.config import load_config
from ecogear.cycles import CAR_CYCLES, load_cycle
from ecogear.harness import CLib
from ecogear.problem import CycleProblem
from ecogear.vehicle import Vehicle

from .conftest import _generate, run_cli

N = 8
WINDOW = [f"speed_mps[{k}]" for k in range(1, N + 1)] + \
    [f"accel_mps2[{k}]" for k in range(1, N + 1)]
GRADES = [f"grade[{k}]" for k in range(1, N + 1)]


@pytest.fixture(scope="module")
def fmu_out(trained_model, tmp_path_factory):
    return _generate(trained_model, tmp_path_factory, "fmu")  # the host build + the FMU


def _signals(problem: CycleProblem, gears: np.ndarray,
             grade: np.ndarray | None = None) -> np.ndarray:
    """Input signals: the window of step t, its grades (T, N; default none, the FMU's 0)
    and the 1-based current gear at time t."""
    dtype = [("time", np.float64)] + [(n, np.float64) for n in WINDOW] + \
        ([(n, np.float64) for n in GRADES] if grade is not None else []) + \
        [("current_gear", np.int32)]
    sig = np.zeros(problem.num_steps, dtype=dtype)
    for t in range(problem.num_steps):
        w = problem.window(t)
        sig["time"][t] = t
        for k in range(N):
            sig[WINDOW[k]][t] = np.float32(w.speed_mps[k])
            sig[WINDOW[N + k]][t] = np.float32(w.accel_mps2[k])
            if grade is not None:
                sig[GRADES[k]][t] = grade[t, k]
        sig["current_gear"][t] = gears[t]
    return sig


def _simulate(fmu, sig: np.ndarray) -> np.ndarray:
    return simulate_fmu(str(fmu), start_time=0.0, stop_time=float(len(sig)), step_size=1.0,
                        output_interval=1.0, input=sig, output=["next_gear", "status"])


def _mismatches(fmu, lib: CLib, names=CAR_CYCLES) -> tuple[int, int]:
    """(differing, compared) decisions: the FMU's output after the doStep from t against
    PREFIX_step on window t, with the current gear alternating so every window is seen
    from both gears."""
    cfg = load_config()
    vehicle = Vehicle(cfg)
    bad = total = 0
    for name in names:
        p = CycleProblem(load_cycle(name), vehicle, cfg.problem.horizon)
        for phase in (0, 1):
            gears = 1 + (np.arange(p.num_steps) + phase) % 2
            res = _simulate(fmu, _signals(p, gears))
            assert len(res) == p.num_steps + 1
            for t in range(p.num_steps):
                w = p.window(t)
                st, g = lib.step(w.speed_mps, w.accel_mps2, int(gears[t]) - 1)
                bad += int(res["next_gear"][t + 1] != g + 1 or res["status"][t + 1] != st)
                total += 1
    return bad, total


def test_fmu_validates_and_names_its_variables(fmu_out):
    fmu = fmu_out / "ecogear.fmu"
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    names = [v.name for v in md.modelVariables]
    assert names == WINDOW + GRADES + ["current_gear", "next_gear", "status"]
    # no direct feedthrough: the outputs depend on no input at the same instant
    assert [o.variable.name for o in md.outputs] == ["next_gear", "status"]
    assert all(o.dependencies == [] for o in md.outputs)
    kinds = {v.name: (v.type, v.causality) for v in md.modelVariables}
    assert kinds["current_gear"] == ("Integer", "input")
    assert kinds["next_gear"] == kinds["status"] == ("Integer", "output")
    assert md.coSimulation.modelIdentifier == "ecogear"
    assert md.defaultExperiment.stepSize == "1.0"
    with zipfile.ZipFile(fmu) as z:
        assert "binaries/linux64/ecogear.so" in z.namelist()
        assert "sources/fmi2Functions.h" in z.namelist()


def test_fmu_reproduces_the_c_on_every_window_from_both_gears(fmu_out):
    lib = CLib(fmu_out / "build" / "libecogear_controller.so")
    bad, total = _mismatches(fmu_out / "ecogear.fmu", lib)
    assert total == 8698 and bad == 0


def test_fmu_sources_recompile_with_fmpy(fmu_out, tmp_path):
    """The FMU without its binary, rebuilt by fmpy's compile (its CMake, the host compiler),
    decides the same."""
    unzipped = tmp_path / "fmu"
    with zipfile.ZipFile(fmu_out / "ecogear.fmu") as z:
        z.extractall(unzipped)
    shutil.rmtree(unzipped / "binaries")
    (tmp_path / "build").mkdir()
    build_platform_binary(unzipped, build_dir=tmp_path / "build")
    assert (unzipped / "binaries" / "linux64" / "ecogear.so").is_file()
    lib = CLib(fmu_out / "build" / "libecogear_controller.so")
    bad, total = _mismatches(unzipped, lib, ["nedc"])
    assert total == 2 * 1180 and bad == 0


def test_fmu_bad_inputs_give_the_c_status(fmu_out):
    """A NaN speed: HELD (1), current gear kept. Gears 0 and 3: ERR_ARG (-1), next_gear as
    it was; the simulation runs on."""
    p = CycleProblem(load_cycle("nedc"), Vehicle(load_config()), N)
    gears = np.full(p.num_steps, 2)
    gears[100], gears[200] = 0, 3
    sig = _signals(p, gears)
    sig["speed_mps[3]"][50] = np.nan
    res = _simulate(fmu_out / "ecogear.fmu", sig)
    assert res["status"][51] == 1 and res["next_gear"][51] == 2
    for t in (100, 200):
        assert res["status"][t + 1] == -1
        assert res["next_gear"][t + 1] == res["next_gear"][t]
    # and on every other step it decides as the library: the simulation ran on
    lib = CLib(fmu_out / "build" / "libecogear_controller.so")
    assert len(res) == p.num_steps + 1
    for t in set(range(p.num_steps)) - {50, 100, 200}:
        w = p.window(t)
        st, g = lib.step(w.speed_mps, w.accel_mps2, 1)
        assert (res["status"][t + 1], res["next_gear"][t + 1]) == (st, g + 1), t


def test_a_flat_road_fmu_reads_the_grade(fmu_out):
    """A flat-road network's FMU still takes grade[1..N]: its shield reads grade[1]. On NEDC
    climbing 20 % it decides as the library's PREFIX_step_graded on that grade, which is
    not what it decides on a flat road."""
    p = CycleProblem(load_cycle("nedc"), Vehicle(load_config()), N)
    gears = 1 + np.arange(p.num_steps) % 2
    grade = np.full((p.num_steps, N), 0.2, np.float32)
    res = _simulate(fmu_out / "ecogear.fmu", _signals(p, gears, grade))
    lib = CLib(fmu_out / "build" / "libecogear_controller.so")
    flat_differs = 0
    for t in range(p.num_steps):
        w = p.window(t)
        st, g = lib.step(w.speed_mps, w.accel_mps2, int(gears[t]) - 1, grade[t])
        assert (res["status"][t + 1], res["next_gear"][t + 1]) == (st, g + 1), t
        flat_differs += (st, g) != lib.step(w.speed_mps, w.accel_mps2, int(gears[t]) - 1)
    assert flat_differs > 0


@pytest.mark.slow
def test_dp_fmu_with_grade_inputs_reproduces_the_c(tmp_path):
    """The DP routine's FMU reads grade[1..N] too: on NEDC with a grade ramp in every window,
    from both gears, the same decisions as its library's PREFIX_step_graded."""
    out = tmp_path / "dp"
    r = run_cli("ecogear-codegen", "--controller", "dp", "--target", "fmu", "--out", str(out),
                "--build")
    assert r.returncode == 0, r.stderr
    fmu = out / "ecogear.fmu"
    assert validate_fmu(str(fmu)) == []
    lib = CLib(out / "build" / "libecogear_controller.so")
    p = CycleProblem(load_cycle("nedc"), Vehicle(load_config()), N)
    ramp = np.linspace(-0.08, 0.08, N, dtype=np.float32)
    grade = ramp[(np.arange(N) + np.arange(p.num_steps)[:, None]) % N]
    bad = 0
    for phase in (0, 1):
        gears = 1 + (np.arange(p.num_steps) + phase) % 2
        res = _simulate(fmu, _signals(p, gears, grade))
        for t in range(p.num_steps):
            w = p.window(t)
            st, g = lib.step(w.speed_mps, w.accel_mps2, int(gears[t]) - 1, grade[t])
            bad += int(res["next_gear"][t + 1] != g + 1 or res["status"][t + 1] != st)
    assert bad == 0


def _master(fmu_path, problem: CycleProblem, measured: bool = False,
            reset_after: int | None = None) -> np.ndarray:
    """A co-simulation master in Python (fmpy's FMI 2.0 API) with ecogear's vehicle model
    as the plant: at each communication point t it sets the window of step t (or the
    measured signals) and the gear engaged, calls doStep(t, 1 s), and engages next_gear for
    step t: the FMU's one step of latency, as ecogear-eval's simulator has it. With
    reset_after, fmi2Reset at that step and the run starts over. Returns the gears."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu_path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu_path)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="master")
    fmu.instantiate()

    def start() -> None:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()

    start()
    gears = np.empty(problem.num_steps, np.int64)
    gear, t, reset = 0, 0, reset_after
    while t < problem.num_steps:
        if t == reset:
            fmu.reset()
            start()
            gear, t, reset = 0, 0, None
            continue
        w = problem.window(t)
        if measured:
            fmu.setReal([vr["speed_now_mps"], vr["accel_last_mps2"]],
                        [w.speed_now, w.accel_last])
        else:
            fmu.setReal([vr[n] for n in WINDOW], [float(np.float32(x)) for x in
                                                  (*w.speed_mps, *w.accel_mps2)])
        fmu.setInteger([vr["current_gear"]], [gear + 1])
        fmu.doStep(currentCommunicationPoint=float(t), communicationStepSize=1.0)
        gear = fmu.getInteger([vr["next_gear"]])[0] - 1
        gears[t] = gear
        t += 1
    fmu.terminate()
    fmu.freeInstance()
    return gears


def test_fmu_in_a_closed_loop_master_is_the_c_in_ecogear_eval(fmu_out):
    """Wiring next_gear back to current_gear (no algebraic loop: no direct feedthrough), on
    NEDC: the same gears, so the same energy and shifts, as the library in ecogear's own
    closed loop; and after fmi2Reset midway the run starts over to the same result."""
    from ecogear.harness import CController
    from ecogear.problem import costs_from
    from ecogear.sim import simulate

    cfg = load_config()
    p = CycleProblem(load_cycle("nedc"), Vehicle(cfg), N)
    ref = simulate(p, CController(fmu_out / "build" / "libecogear_controller.so"),
                   costs_from(cfg))
    gears = _master(fmu_out / "ecogear.fmu", p, reset_after=600)
    assert np.array_equal(gears, ref.gears)
    idx = np.arange(p.num_steps)
    assert float(p.table.energy_j[idx, gears].sum()) == ref.energy_j


@pytest.mark.slow
def test_measured_preview_fmu_predicts_its_own_window(decay_model, tmp_path):
    """The decay model's FMU takes speed now and last acceleration only; in the closed-loop
    master on NEDC it decides as the library predicting its own window
    (PREFIX_step_measured, ecogear-eval's --controller c under that preview)."""
    from ecogear.harness import CController
    from ecogear.preview import preview_from
    from ecogear.problem import costs_from
    from ecogear.sim import simulate

    out = tmp_path / "gen"
    r = run_cli("ecogear-codegen", "--model", str(decay_model), "--target", "fmu", "--out",
                str(out), "--build")
    assert r.returncode == 0, r.stderr
    fmu = out / "ecogear.fmu"
    assert validate_fmu(str(fmu)) == []
    names = [v.name for v in read_model_description(str(fmu)).modelVariables]
    assert names[:2] == ["speed_now_mps", "accel_last_mps2"] and names[2:2 + N] == GRADES
    cfg = load_config(str(decay_model.parent / "decay.toml"))
    vehicle = Vehicle(cfg)
    preview = preview_from(cfg, vehicle.top_speed_mps)
    p = CycleProblem(load_cycle("nedc"), vehicle, N, preview)
    ctrl = CController(out / "build" / "libecogear_controller.so", preview)
    assert ctrl.measured
    ref = simulate(p, ctrl, costs_from(cfg))
    assert np.array_equal(_master(fmu, p, measured=True), ref.gears)
