"""The AUTOSAR Classic software component (`--autosar`, issue #20): the ARXML loads in
autosar-data's strict mode against AUTOSAR 4.3.0, in schema order, every reference resolved;
its ports, data elements and the runnable's access points are the Rte_ calls of the wrapper
and of the test RTE; over the test RTE the runnable decides as the library on every NEDC
window (with a grade), on the host and on the Cortex-A15 under qemu, and a shift margin from
its parameter port changes the decisions as the Python model predicts; on the Cortex-M7
board the self-tests pass with the calibration initialised from flash."""

import re
import shutil
import struct
import subprocess

import numpy as np
import pytest
import torch

from ecogear.codegen.autosar import SCHEMA, check_arxml
from ecogear.codegen.targets import TARGETS
from ecogear.config import load_config
from ecogear.cycles import MAX_GRADE, load_cycle
from ecogear.errors import EcogearError
from ecogear.nn.artifacts import load_model
from ecogear.nn.decision import shielded_argmax, with_margin
from ecogear.nn.features import window_features
from ecogear.problem import CycleProblem
from ecogear.vehicle import Vehicle

from .conftest import ROOT, host_and_target_lines, run_cli, target_cc

C_DIR = ROOT / "tests" / "c"
TOL = 1e-5  # near-ties of the logits, as test_a2l


def _model(out):
    import autosar_data

    model = autosar_data.AutosarModel()
    for name in ("ecogear_swc.arxml", "ecogear_platform_types.arxml"):
        f, warnings = model.load_file(str(out / "autosar" / name), strict=True)
        assert warnings == [] and f.version == getattr(autosar_data.AutosarVersion, SCHEMA)
    assert model.check_references() == []
    return model


def _text(e, name):
    return e.get_sub_element(name).character_data


def _rte_calls(model) -> dict[str, tuple[str, str]]:
    """Rte_ call -> (port, element), from the component's ports and their interfaces."""
    swc = model.get_element_by_path("/ecogear/SwComponentTypes/ecogear_swc")
    calls = {}
    for port in swc.get_sub_element("PORTS").sub_elements:
        required = port.element_name == "R-PORT-PROTOTYPE"
        tref = port.get_sub_element("REQUIRED-INTERFACE-TREF" if required
                                    else "PROVIDED-INTERFACE-TREF")
        iface = tref.reference_target
        name = _text(port, "SHORT-NAME")
        if iface.element_name == "PARAMETER-INTERFACE":
            assert required
            for prm in iface.get_sub_element("PARAMETERS").sub_elements:
                calls[f"Rte_Prm_{name}_{_text(prm, 'SHORT-NAME')}"] = (name, _text(prm,
                                                                                 "SHORT-NAME"))
            continue
        assert iface.element_name == "SENDER-RECEIVER-INTERFACE"
        for de in iface.get_sub_element("DATA-ELEMENTS").sub_elements:
            kind = "Read" if required else "Write"
            calls[f"Rte_{kind}_{name}_{_text(de, 'SHORT-NAME')}"] = (name, _text(de,
                                                                               "SHORT-NAME"))
    return calls


def test_arxml_ports_match_the_runnable_and_the_test_rte(arm_cal, trained_model):
    """Every port's data element is one Rte_ call of the runnable and one declaration of the
    test RTE, and one access point of the runnable's entity; the timing event's period, the
    window's size, the symbol and the parameter component's initial values are the routine's."""
    import json

    model = _model(arm_cal)
    calls = _rte_calls(model)
    src = (arm_cal / "autosar" / "ecogear_swc.c").read_text()
    used = set(re.findall(r"\b(Rte_(?:Read|Write|Prm)_\w+)\s*\(", src))
    assert used == set(calls) and len(calls) == 7, (used, set(calls))
    rte = (arm_cal / "autosar" / "test_rte" / "Rte_ecogear_swc.h").read_text()
    assert set(re.findall(r"\b(Rte_(?:Read|Write|Prm)_\w+)\(", rte)) == set(calls)
    # the runnable's access points: reads as receive points by argument (explicit Rte_Read),
    # writes as send points (Rte_Write), the parameter as a parameter access (Rte_Prm)
    run = model.get_element_by_path("/ecogear/SwComponentTypes/ecogear_swc/Behavior/Run")
    points = {}
    for group, kind in (("DATA-RECEIVE-POINT-BY-ARGUMENTS", "Read"),
                        ("DATA-SEND-POINTS", "Write"), ("PARAMETER-ACCESSS", "Prm")):
        for acc in run.get_sub_element(group).sub_elements:
            iref = acc.get_sub_element("ACCESSED-VARIABLE" if kind != "Prm"
                                       else "ACCESSED-PARAMETER").get_sub_element_at(0)
            port = iref.get_sub_element("PORT-PROTOTYPE-REF").reference_target
            data = iref.get_sub_element("TARGET-DATA-PROTOTYPE-REF").reference_target
            points[f"Rte_{kind}_{_text(port, 'SHORT-NAME')}_{_text(data, 'SHORT-NAME')}"] = 1
    assert set(points) == set(calls)
    symbol = _text(run, "SYMBOL")
    assert re.search(rf"^void {symbol}\(void\)$", src, re.M)
    manifest = json.loads((trained_model / "manifest.json").read_text())
    tick = model.get_element_by_path("/ecogear/SwComponentTypes/ecogear_swc/Behavior/Tick")
    assert float(_text(tick, "PERIOD")) == manifest["config"]["problem"]["dt_s"]
    window = model.get_element_by_path("/ecogear/ImplementationDataTypes/ecogear_Window")
    elem = window.get_sub_element("SUB-ELEMENTS").get_sub_element_at(0)
    assert int(_text(elem, "ARRAY-SIZE")) == manifest["network"]["horizon"]
    prm = model.get_element_by_path("/ecogear/SwComponentTypes/ecogear_cal_params/Calibration")
    init = [float(_text(v, "VALUE")) for v in prm.get_sub_element("PROVIDED-COM-SPECS")
            .get_sub_element_at(0).get_sub_element("INIT-VALUE").get_sub_element_at(0)
            .get_sub_element("FIELDS").sub_elements]
    cfg = load_config()
    assert init == pytest.approx([manifest["controller"]["shift_margin"],
                                  Vehicle(cfg).top_speed_mps, cfg.codegen.max_accel_mps2,
                                  MAX_GRADE], rel=1e-6)


def test_check_arxml_refuses_a_broken_file(arm_cal, tmp_path):
    """The generator's own check fails on an element out of its schema order and on a
    reference that resolves to nothing (strict loading alone misses the first)."""
    out = tmp_path / "o"
    shutil.copytree(arm_cal / "autosar", out / "autosar")
    f = out / "autosar" / "ecogear_swc.arxml"
    good = f.read_text()
    check_arxml(out, "ecogear")
    f.write_text(good.replace("<IS-SERVICE>false</IS-SERVICE>\n              <DATA-ELEMENTS>",
                              "<DATA-ELEMENTS>", 1).replace(
        "</DATA-ELEMENTS>\n            </SENDER-RECEIVER-INTERFACE>",
        "</DATA-ELEMENTS><IS-SERVICE>false</IS-SERVICE></SENDER-RECEIVER-INTERFACE>", 1))
    with pytest.raises(EcogearError, match="IS-SERVICE after DATA-ELEMENTS"):
        check_arxml(out, "ecogear")
    f.write_text(good.replace("ecogear_GearIf</REQUIRED", "ecogear_Gear</REQUIRED", 1))
    with pytest.raises(EcogearError, match="resolves to nothing: /ecogear/PortInterfaces/"):
        check_arxml(out, "ecogear")
    f.write_text(good.replace("<SHORT-NAME>Tick<", "<SHORT-NAME>_Tick<", 1))
    with pytest.raises(EcogearError, match="ecogear_swc.arxml: not valid AUTOSAR"):
        check_arxml(out, "ecogear")


def _windows(vehicle) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Every NEDC window from both gears, on a rolling road (+-3 %, a 300 s period); every
    50th window sees a grade beyond the guard's limit at its last step."""
    p = CycleProblem(load_cycle("nedc"), vehicle, 8)
    rows = []
    for t in range(p.num_steps):
        w = p.window(t)
        grade = (0.03 * np.sin(2 * np.pi * (t + np.arange(8)) / 300)).astype(np.float32)
        if _steep(t):
            grade[7] = 1.2 * MAX_GRADE
        for g in range(vehicle.num_gears):
            rows.append((g, w.speed_mps.astype(np.float32), w.accel_mps2.astype(np.float32),
                         grade))
    return rows


def _steep(t: int) -> bool:
    return t % 50 == 25


def _held(rows) -> list[bool]:
    """The rows whose window the guard must hold: the steep ones."""
    return [bool(np.abs(gr).max() > MAX_GRADE) for _, _, _, gr in rows]


def _hx(a: np.ndarray) -> str:
    return " ".join(f"{v:08x}" for v in a.view(np.uint32))


@pytest.fixture(scope="module")
def swc_programs(arm_cal, tmp_path_factory):
    """tests/c/swc_all.c over the test RTE, for the host (from the generated sources) and the
    Cortex-A15 (against the built library), and the windows file."""
    tmp = tmp_path_factory.mktemp("swc")
    a = arm_cal / "autosar"
    common = [f"-I{arm_cal}", f"-I{a / 'test_rte'}", f"-I{C_DIR}", "-DSWC_CAL",
              str(C_DIR / "swc_all.c"), str(a / "ecogear_swc.c"),
              str(a / "test_rte" / "ecogear_rte_test.c")]
    h, x = tmp / "swc_host", tmp / "swc_arm"
    subprocess.run(["gcc", "-std=c99", "-O2", "-fno-math-errno", "-Wall", "-Wextra", "-Werror",
                    f"-I{arm_cal / 'runtime'}", *common, str(arm_cal / "ecogear_controller.c"),
                    str(arm_cal / "ecogear_weights.c"), "-o", str(h)], check=True)
    subprocess.run(target_cc("arm", arm_cal) + ["-Wall", "-Wextra", "-Werror", *common,
                                                str(arm_cal / "build" / "libecogear_controller.a"),
                                                "-o", str(x)], check=True)
    vehicle = Vehicle(load_config())
    rows = _windows(vehicle)
    path = tmp / "windows.txt"
    path.write_text("".join(f"{g} {_hx(s)} {_hx(a)} {_hx(gr)}\n" for g, s, a, gr in rows))
    return h, x, path, rows


def test_the_runnable_decides_as_the_library_on_every_nedc_window(swc_programs):
    h, x, path, rows = swc_programs
    lines_h, lines_a = host_and_target_lines(h, x, path, "arm")
    assert len(lines_h) == len(rows) == len(lines_a)
    for lines in (lines_h, lines_a):
        pairs = [ln.split() for ln in lines]
        differ = [i for i, (s, g, ls, lg) in enumerate(pairs) if (s, g) != (ls, lg)]
        assert not differ, f"{len(differ)} windows differ, first {pairs[differ[0]]}"
    assert lines_h == lines_a
    st = [int(ln.split()[0]) for ln in lines_a]
    print(f"{len(rows)} NEDC windows x gears: runnable = library on host and A15; status "
          f"OK {st.count(0)}, HELD {st.count(1)}, SHIELDED {st.count(2)}")
    # the grade port reaches the routine: exactly the steep windows are held, in their gear
    assert [s == 1 for s in st] == _held(rows)
    assert all(int(ln.split()[1]) == row[0] for ln, row in zip(lines_a, rows, strict=True)
               if ln.split()[0] == "1")


def test_a_margin_from_the_parameter_port_decides_as_python_predicts(swc_programs,
                                                                    trained_model):
    """On the A15 under qemu: the parameter port's shift margin, trained + 1.5, gives the
    decisions the Python model predicts with that margin (but at near-ties), and other
    decisions than the trained margin on some windows."""
    h, x, path, rows = swc_programs
    net, manifest = load_model(trained_model)
    margin = np.float32(manifest["controller"]["shift_margin"] + 1.5)
    arg = f"{struct.unpack('<I', struct.pack('<f', margin))[0]:08x}"
    with open(path) as f:
        r = subprocess.run(TARGETS["arm"].command(str(x)) + [arg], stdin=f, capture_output=True,
                           text=True, check=True, timeout=600)
    got = [ln.split() for ln in r.stdout.splitlines()]
    base = [ln.split() for ln in host_and_target_lines(h, x, path, "arm")[1]]
    vehicle = Vehicle(load_config())
    g = np.array([row[0] for row in rows])
    sp = np.stack([row[1] for row in rows])
    ac = np.stack([row[2] for row in rows])
    gr = np.stack([row[3] for row in rows])
    with torch.no_grad():
        z = net.logits(torch.from_numpy(window_features(sp, ac, g, net.spec, gr)))[:, 0].numpy()
    allowed = vehicle.step_table(sp[:, 0].astype(np.float64), ac[:, 0].astype(np.float64),
                                 gr[:, 0].astype(np.float64)).allowed
    checked = changed = 0
    held = _held(rows)
    for i, (st, gear, _, _) in enumerate(got):
        assert (st == "1") == held[i], i
        if held[i]:
            continue
        zi = with_margin(z[i], int(g[i]), float(margin))
        top = np.sort(zi)
        if top[-1] - top[-2] >= TOL:
            assert int(gear) == shielded_argmax(zi, allowed[i]), (i, rows[i][0])
            checked += 1
        changed += gear != base[i][1]
    free = held.count(False)
    print(f"margin {margin:.3f}: {checked} of the {free} windows not held as Python predicts "
          f"(the rest near-ties), {changed} decide otherwise than with the trained margin")
    assert checked >= 0.99 * free and changed > 0


def test_the_m7_board_runs_the_component_with_its_calibration_from_flash(trained_model,
                                                                        tmp_path):
    """Bare metal: the calibration section is a working page in RAM initialised from flash
    (the memory map copies it with .data), so the self-test (every golden window through
    PREFIX_calibration) and the runnable's self-test pass on qemu's MPS2 board."""
    out = tmp_path / "m7"
    r = run_cli("ecogear-codegen", "--model", str(trained_model), "--target", "cortex-m7",
                "--out", str(out), "--build", "--calibration", "--autosar")
    assert r.returncode == 0, r.stderr
    for prog in ("ecogear_selftest", "ecogear_swc_test"):
        r = subprocess.run(TARGETS["cortex-m7"].command(str(out / "build" / prog)),
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0 and " 0 failures" in r.stdout, r.stdout[-2000:]


def test_autosar_of_the_dp_and_the_refusals(trained_model, decay_model, tmp_path):
    """The DP (no dwell) as a component: without --calibration no parameter port and
    step_graded; with it, its five parameters (the dwell a sint32) and a runnable whose
    self-test passes on the host. A measured-preview model, a DP with a dwell and a prefix
    that is no AUTOSAR short name are refused in one line, with nothing written."""
    out = tmp_path / "dp"
    r = run_cli("ecogear-codegen", "--controller", "dp", "--target", "host", "--out", str(out),
                "--autosar")
    assert r.returncode == 0, r.stderr
    check_arxml(out, "ecogear")
    src = (out / "autosar" / "ecogear_swc.c").read_text()
    assert "ecogear_step_graded(" in src and "Rte_Prm" not in src
    assert "PARAMETER" not in (out / "autosar" / "ecogear_swc.arxml").read_text()
    out = tmp_path / "dp_cal"
    r = run_cli("ecogear-codegen", "--controller", "dp", "--target", "host", "--out", str(out),
                "--autosar", "--calibration", "--build")
    assert r.returncode == 0, r.stderr
    model = _model(out)
    cal = model.get_element_by_path("/ecogear/ImplementationDataTypes/ecogear_CalType")
    types = {_text(e, "SHORT-NAME"): _text(e.get_sub_element("SW-DATA-DEF-PROPS")
                                          .get_sub_element_at(0).get_sub_element_at(0),
                                          "IMPLEMENTATION-DATA-TYPE-REF").rsplit("/", 1)[1]
             for e in cal.get_sub_element("SUB-ELEMENTS").sub_elements}
    assert types == {"shift_cost_j": "float32", "dwell_steps": "sint32",
                     "top_speed_mps": "float32", "max_accel_mps2": "float32",
                     "max_grade": "float32"}
    assert "ecogear_step_cal(" in (out / "autosar" / "ecogear_swc.c").read_text()
    r = subprocess.run([str(out / "build" / "ecogear_swc_test")], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and " 0 failures" in r.stdout, r.stdout
    dwell = tmp_path / "dwell.toml"
    dwell.write_text("[problem]\nmin_dwell_s = 3.0\n")
    for args, message in [
            (["--model", str(decay_model)], "--autosar: the model was trained for the decay"),
            (["--controller", "dp", "--config", str(dwell)], "--autosar: the DP's minimum dwell"),
            (["--model", str(trained_model), "--prefix", "_gear"], "--prefix: '_gear' is not"),
            (["--model", str(trained_model), "--prefix", "gear__box"], "'gear__box' is not")]:
        bad = tmp_path / "bad"
        r = run_cli("ecogear-codegen", *args, "--target", "host", "--out", str(bad), "--autosar")
        assert r.returncode != 0 and message in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and not bad.exists()
