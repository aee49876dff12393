"""`ecogear-codegen --target fmu` of an eco-drive model: the FMI 2.0 co-simulation FMU passes
`fmpy validate`, names the horizon and the scalars of PREFIX_step as its variables (the set
speed and time weight starting at the model's own), drives a route in ecogear's closed loop
exactly as the host library through ctypes does (a Python master on fmpy's FMI 2.0 API, one
doStep every step of road, fmi2Reset midway starting the run over), and answers bad inputs
with the C status instead of a crash of the importer."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from ecogear.codegen.ecodrive import setup_of
from ecogear.ecodrive.harness import EcoCController
from ecogear.ecodrive.mission import Mission
from ecogear.ecodrive.sim import Decision, Observation, simulate

from .conftest import _generate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def eco_fmu(eco_model, tmp_path_factory):
    return _generate(eco_model, tmp_path_factory, "fmu")  # the host build + the FMU


class FMUMaster:
    """The FMU as an eco-drive controller: at each point the master sets the map's horizon,
    the speed, the set speed, the time weight and the gear engaged, calls doStep (the time
    the step takes at the speed now), and reads the target speed and the gear. HELD (an
    input out of range) holds the speed, as the C's ECU task does."""

    name = "fmu"

    def __init__(self, path, time_w: float, reset_at: int | None = None) -> None:
        md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.n = sum(1 for v in md.modelVariables if v.name.startswith("grade["))
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName="master")
        self.fmu.instantiate()
        self.time_w, self.reset_at, self.t = time_w, reset_at, 0.0
        self.statuses: list[int] = []

    def start(self) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def reset(self, mission: Mission) -> None:
        self.start()

    def decide(self, obs: Observation) -> Decision:
        if obs.i == self.reset_at:  # start over: the start values again, then this point
            self.fmu.reset()
            self.start()
        names = ([f"grade[{k}]" for k in range(1, self.n + 1)]
                 + [f"limit_mps[{k}]" for k in range(1, self.n + 1)]
                 + ["speed_now_mps", "set_speed_mps", "time_weight_w"])
        values = [*obs.grade, *obs.limit, np.float32(obs.speed), np.float32(obs.set_speed),
                  self.time_w]
        self.fmu.setReal([self.vr[n] for n in names], [float(v) for v in values])
        self.fmu.setInteger([self.vr["current_gear"]], [obs.gear + 1])
        dt = obs.mission.step_m / max(obs.speed, 1.0)  # the time the step takes
        self.fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=dt)
        self.t += dt
        st, gear = self.fmu.getInteger([self.vr["status"], self.vr["next_gear"]])
        self.statuses.append(st)
        assert st in (0, 1, 2), f"status {st} at point {obs.i}"
        if st == 1:
            return Decision(obs.speed, obs.gear)
        return Decision(self.fmu.getReal([self.vr["target_speed_mps"]])[0], gear - 1)

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def test_the_fmu_validates_and_names_the_routines_inputs(eco_model, eco_fmu):
    fmu = eco_fmu / "ecogear.fmu"
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    manifest = json.loads((eco_model / "manifest.json").read_text())
    n = round(manifest["config"]["ecodrive"]["horizon_m"] / manifest["config"]["ecodrive"]
              ["step_m"])
    v = {x.name: x for x in md.modelVariables}
    assert [x.name for x in md.modelVariables] == (
        [f"grade[{k}]" for k in range(1, n + 1)] + [f"limit_mps[{k}]" for k in range(1, n + 1)]
        + ["speed_now_mps", "set_speed_mps", "time_weight_w", "target_speed_mps",
           "current_gear", "next_gear", "status"])
    assert {x.name for x in md.modelVariables if x.causality == "output"} == {
        "target_speed_mps", "next_gear", "status"}
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    set_speed = manifest["config"]["ecodrive"]["set_speed_kmh"] / 3.6
    assert float(v["set_speed_mps"].start) == pytest.approx(set_speed, rel=1e-6)
    assert float(v["time_weight_w"].start) == pytest.approx(
        manifest["problem"]["time_weight_w"], rel=1e-6)
    # the start values are the instance's: read back before any input is set
    fmu = FMUMaster(fmu, 0.0)
    fmu.start()
    got = fmu.fmu.getReal([fmu.vr["set_speed_mps"], fmu.vr["time_weight_w"],
                           fmu.vr["target_speed_mps"]])
    assert got == pytest.approx([float(v["set_speed_mps"].start),
                                 float(v["time_weight_w"].start), 0.0], rel=1e-12)
    fmu.close()


def test_the_fmu_in_a_closed_loop_master_drives_as_the_c(eco_model, eco_fmu):
    """On the model's route: the same speeds and gears at every point as the host library in
    ecogear's closed loop, so the same energy and shifts, with fmi2Reset midway."""
    s = setup_of(json.loads((eco_model / "manifest.json").read_text()), eco_model, None)
    m = s.mission("epa65")
    lam = float(np.float32(s.time_weight))
    ref = simulate(m, EcoCController(eco_fmu / "build" / "libecogear_controller.so", s, lam,
                                     eco_model), s.cfg, s.model, s.driver())
    master = FMUMaster(eco_fmu / "ecogear.fmu", lam, reset_at=m.num_steps // 2)
    got = simulate(m, master, s.cfg, s.model, s.driver())
    master.close()
    assert ref.engaged_steps > 100 and len(master.statuses) == ref.engaged_steps
    assert np.array_equal(got.gears, ref.gears)
    assert np.array_equal(got.speeds, ref.speeds)
    assert (got.energy_j, got.shifts, got.time_s) == (ref.energy_j, ref.shifts, ref.time_s)


def test_the_fmu_answers_bad_inputs_with_the_c_status(eco_fmu):
    fmu = FMUMaster(eco_fmu / "ecogear.fmu", 0.0)
    fmu.start()
    vr, n = fmu.vr, fmu.n
    limits = [vr[f"limit_mps[{k}]"] for k in range(1, n + 1)]

    def step(gear: int = 3, dt: float = 2.0) -> tuple[int, int, float]:
        fmu.fmu.setInteger([vr["current_gear"]], [gear])
        fmu.fmu.doStep(currentCommunicationPoint=fmu.t, communicationStepSize=dt)
        st, g = fmu.fmu.getInteger([vr["status"], vr["next_gear"]])
        return st, g, fmu.fmu.getReal([vr["target_speed_mps"]])[0]

    fmu.fmu.setReal(limits, [80 / 3.6] * n)
    fmu.fmu.setReal([vr["speed_now_mps"]], [75 / 3.6])
    st, gear, target = step()
    assert st in (0, 2) and 1 <= gear <= 4 and 60 / 3.6 < target < 86 / 3.6
    # a stop close ahead: no authority, the outputs kept
    fmu.fmu.setReal(limits, [0.0] * n)
    assert step(gear=2) == (3, gear, target)
    # a grade that is not finite: HELD, the gear kept, the speed held
    fmu.fmu.setReal(limits, [80 / 3.6] * n)
    fmu.fmu.setReal([vr["grade[1]"]], [math.nan])
    assert step(gear=2) == (1, 2, pytest.approx(75 / 3.6, rel=1e-6))
    fmu.fmu.setReal([vr["grade[1]"]], [0.0])
    # a gear out of range: ERR_ARG and fmi2Warning (fmpy passes a warning), the outputs kept
    assert step(gear=0) == (-1, 2, pytest.approx(75 / 3.6, rel=1e-6))
    # an output cannot be set, and a step must be positive: fmi2Error
    with pytest.raises(FMICallException):
        fmu.fmu.setReal([vr["target_speed_mps"]], [1.0])
    with pytest.raises(FMICallException):
        step(dt=0.0)
    fmu.close()
