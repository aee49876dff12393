"""One physics on a graded road: the generated C's feasibility shield reads the grade, so
C and Python decide the same on steep climbs and descents, and models with the grade input
generate, self-test (host and ARM) and run in closed loop like any other."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ecogear.harness import CLib

from .conftest import run_cli

QEMU = ["qemu-arm", "-cpu", "cortex-a15"]


def _stop_and_go(path: Path, grade: float) -> Path:
    """Four trips on a constant grade: a launch to 10 m/s, 10 s cruise, then 0.5 m/s^2 to
    18 m/s, 10 s cruise, braking to a stop. On a 20 % climb 2nd gear cannot pull the
    0.5 m/s^2 stretch (about 3,950 N against 3,780 N), which a flat-road view allows."""
    v: list[float] = []
    for _ in range(4):
        v += [float(k) for k in range(11)] + [10.0] * 10 + [10 + 0.5 * k for k in range(1, 17)]
        v += [18.0] * 10 + [18.0 - 18.0 * k / 14 for k in range(1, 15)] + [0.0] * 3
    path.write_text("time_s,speed_mps,grade\n" + "".join(
        f"{t},{s!r},{grade}\n" for t, s in enumerate(v)))
    return path


@pytest.fixture(scope="module")
def graded_cycles(tmp_path_factory):
    d = tmp_path_factory.mktemp("graded")
    return [_stop_and_go(d / "climb20.csv", 0.20), _stop_and_go(d / "descent20.csv", -0.20)]


def _closed_loop(model: Path, lib: Path, cycles: list[Path], out: Path) -> dict:
    args = ["ecogear-eval", "--controller", "dp", "--controller", "nn", "--controller", "c",
            "--model", str(model), "--c-lib", str(lib), "--json", str(out), "--no-progress"]
    for c in cycles:
        args += ["--cycle", str(c)]
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    return json.loads(out.read_text())


@pytest.mark.parametrize("which", ["flat-road model", "grade model"])
def test_c_and_python_decide_the_same_on_steep_grades(which, trained_model, host, grade_model,
                                                      grade_host, graded_cycles, tmp_path):
    model, gen = (trained_model, host) if which == "flat-road model" else (grade_model,
                                                                           grade_host)
    res = _closed_loop(model, gen / "build" / "libecogear_controller.so", graded_cycles,
                       tmp_path / "r.json")
    for name, cyc in res["cycles"].items():
        ctrls = cyc["controllers"]
        nn, c = ctrls["nn"], ctrls["c"]
        assert (nn["energy_kwh"], nn["shifts"]) == (c["energy_kwh"], c["shifts"]), name
        assert nn["disallowed_steps"] == c["disallowed_steps"] == 0, name
        assert ctrls["dp"]["disallowed_steps"] == 0
    # The climb needs the grade: the same routine told the road is flat (PREFIX_step_graded
    # with zeros, as the shield was before it read the grade) lets 2nd gear through.
    from ecogear.config import load_config
    from ecogear.cycles import load_cycle
    from ecogear.problem import CycleProblem, costs_from
    from ecogear.sim import simulate
    from ecogear.vehicle import Vehicle

    lib = CLib(gen / "build" / "libecogear_controller.so")

    class FlatRoad:
        name = "flat"

        def decide(self, w, gear, held):
            return lib.step(w.speed_mps, w.accel_mps2, gear)[1]

    cfg = load_config()
    climb = CycleProblem(load_cycle(str(graded_cycles[0])), Vehicle(cfg), 8)
    assert simulate(climb, FlatRoad(), costs_from(cfg)).disallowed_steps > 0


def test_grade_model_selftest_on_host_and_arm(grade_host, grade_arm):
    for cmd in ([str(grade_host / "build" / "ecogear_selftest")],
                QEMU + [str(grade_arm / "build" / "ecogear_selftest")]):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stdout
        assert "0 failures" in r.stdout
    header = (grade_host / "ecogear_controller.h").read_text()
    # a grade model has no flat-road entry point to call by mistake
    assert "ecogear_step_graded(" in header and "ecogear_step(" not in header


def test_grade_changes_the_grade_models_decision(grade_host):
    """The grade window is a network input: the logits move with it."""
    lib = CLib(grade_host / "build" / "libecogear_controller.so")
    assert lib.num_inputs == 3 * 8 + 2
    speed, accel = np.full(8, 12.0, np.float32), np.zeros(8, np.float32)
    st0, flat = lib.plan(speed, accel, 1)
    st1, climb = lib.plan(speed, accel, 1, np.full(8, 0.1, np.float32))
    assert st0 == st1 == 0 and np.abs(flat - climb).max() > 1e-3
    # and a grade beyond +-0.5 is held, as a cycle CSV's would be refused
    assert lib.step(speed, accel, 1, np.full(8, 0.6, np.float32)) == (1, 1)
