"""The eco-drive routine as an AUTOSAR Classic software component (`--autosar`): the ARXML
loads in autosar-data's strict mode against AUTOSAR 4.3.0, every reference resolved; its
ports' data elements are the runnable's Rte_ calls, the test RTE's declarations and the
runnable's access points; the runnable runs when the map's horizon arrives (a
DATA-RECEIVED-EVENT on Horizon/grade); over the test RTE it writes what the library decides
on the golden horizons, and holds, refuses or stands by on missing inputs, on the host and on
the Cortex-A15 under qemu."""

from __future__ import annotations

import json
import re
import subprocess

import pytest

from .conftest import _need_cross_tools, run_cli
from .test_autosar import _model, _rte_calls, _text

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def eco_swc(eco_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("eco_swc") / "host"
    r = run_cli("ecogear-codegen", "--model", str(eco_model), "--target", "host", "--out",
                str(out), "--build", "--autosar")
    assert r.returncode == 0, r.stderr
    return out


def test_arxml_ports_match_the_runnable_and_the_test_rte(eco_swc, eco_model):
    model = _model(eco_swc)
    calls = _rte_calls(model)
    src = (eco_swc / "autosar" / "ecogear_swc.c").read_text()
    used = set(re.findall(r"\b(Rte_(?:Read|Write|Prm)_\w+)\s*\(", src))
    assert used == set(calls) and len(calls) == 9, (used, set(calls))
    assert {c for c in calls if c.startswith("Rte_Write")} == {
        "Rte_Write_NextGear_gear", "Rte_Write_TargetSpeed_speed", "Rte_Write_Status_status"}
    rte = (eco_swc / "autosar" / "test_rte" / "Rte_ecogear_swc.h").read_text()
    assert set(re.findall(r"\b(Rte_(?:Read|Write|Prm)_\w+)\(", rte)) == set(calls)
    assert "Std_ReturnType Rte_Read_SpeedNow_speed(float32 *data);" in rte
    assert "Std_ReturnType Rte_Write_TargetSpeed_speed(float32 data);" in rte
    run = model.get_element_by_path("/ecogear/SwComponentTypes/ecogear_swc/Behavior/Run")
    points = set()
    for group, kind in (("DATA-RECEIVE-POINT-BY-ARGUMENTS", "Read"),
                        ("DATA-SEND-POINTS", "Write")):
        for acc in run.get_sub_element(group).sub_elements:
            iref = acc.get_sub_element("ACCESSED-VARIABLE").get_sub_element_at(0)
            port = iref.get_sub_element("PORT-PROTOTYPE-REF").reference_target
            data = iref.get_sub_element("TARGET-DATA-PROTOTYPE-REF").reference_target
            points.add(f"Rte_{kind}_{_text(port, 'SHORT-NAME')}_{_text(data, 'SHORT-NAME')}")
    assert points == set(calls)
    assert re.search(rf"^void {_text(run, 'SYMBOL')}\(void\)$", src, re.M)
    # no timing event: the runnable runs when the horizon arrives, once per step of road
    ev = model.get_element_by_path(
        "/ecogear/SwComponentTypes/ecogear_swc/Behavior/HorizonReceived")
    assert ev.element_name == "DATA-RECEIVED-EVENT"
    iref = ev.get_sub_element("DATA-IREF")
    assert _text(iref.get_sub_element("CONTEXT-R-PORT-REF").reference_target,
                 "SHORT-NAME") == "Horizon"
    assert _text(iref.get_sub_element("TARGET-DATA-ELEMENT-REF").reference_target,
                 "SHORT-NAME") == "grade"
    assert model.get_element_by_path("/ecogear/SwComponentTypes/ecogear_swc/Behavior/Tick") \
        is None
    cfg = json.loads((eco_model / "manifest.json").read_text())["config"]["ecodrive"]
    window = model.get_element_by_path("/ecogear/ImplementationDataTypes/ecogear_Window")
    elem = window.get_sub_element("SUB-ELEMENTS").get_sub_element_at(0)
    assert int(_text(elem, "ARRAY-SIZE")) == round(cfg["horizon_m"] / cfg["step_m"])


def test_the_runnable_writes_what_the_library_decides_on_host_and_a15(eco_swc, eco_model,
                                                                       tmp_path):
    r = subprocess.run([str(eco_swc / "build" / "ecogear_swc_test")], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and re.search(r"swc test: 96 cases, 0 failures", r.stdout), \
        r.stdout + r.stderr
    _need_cross_tools()
    out = tmp_path / "arm"
    r = run_cli("ecogear-codegen", "--model", str(eco_model), "--target", "arm", "--out",
                str(out), "--build", "--autosar")
    assert r.returncode == 0, r.stderr
    r = subprocess.run(["qemu-arm", "-cpu", "cortex-a15", str(out / "build" / "ecogear_swc_test")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "96 cases, 0 failures" in r.stdout, r.stdout + r.stderr
