"""Measurement of the eco-drive routine for a production ECU build: PREFIX_step_meas fills the
caller's PREFIX_meas (status, gear, target and asked speed, the first pair's logits, the
band, the allowed gears) as PREFIX_step, PREFIX_first and PREFIX_band decide; --a2l
describes the ECU task's ecu_meas in an A2L that a2ltool checks and updates to the same
addresses, and pya2ldb reads back as the ELF has it, with limits from the routine; a host
build is refused. (The calibration's characteristics: tests/test_ecodrive_cal.py.)"""

from __future__ import annotations

import ctypes
import json
import subprocess

import numpy as np
import pytest

from ecogear.codegen.a2l import MEAS_SYMBOL, struct_fields
from ecogear.codegen.ecodrive import setup_of
from ecogear.ecodrive.harness import EcoCLib
from ecogear.ecodrive.mission import band

from .conftest import _need_cross_tools, run_cli
from .test_a2l import a2l_measurements, a2ltool_addresses

pytestmark = pytest.mark.slow


def _meas_type(gears: int) -> type:
    """PREFIX_meas of an eco-drive routine with `gears` gears, as ctypes lays it out."""
    return type(f"EcoMeas{gears}", (ctypes.Structure,), {"_fields_": [
        ("status", ctypes.c_int32), ("next_gear", ctypes.c_int32),
        ("target_speed", ctypes.c_float), ("asked_speed", ctypes.c_float),
        ("score", ctypes.c_float * gears), ("band_hi", ctypes.c_float),
        ("band_lo", ctypes.c_float), ("allowed", ctypes.c_uint32)]})


def test_step_meas_measures_the_decision(eco_model, eco_host):
    s = setup_of(json.loads((eco_model / "manifest.json").read_text()), eco_model, None)
    so = eco_host / "build" / "libecogear_controller.so"
    c = EcoCLib(so)
    g_count, k = c.num_gears, c.horizon
    Meas = _meas_type(g_count)
    f32 = ctypes.POINTER(ctypes.c_float)
    f = ctypes.CDLL(str(so)).ecogear_step_meas
    f.argtypes = [f32, f32, ctypes.c_float, ctypes.c_float, ctypes.c_float, ctypes.c_int32,
                  ctypes.POINTER(ctypes.c_int32), f32, ctypes.POINTER(Meas)]
    f.restype = ctypes.c_int32

    def step_meas(grade, limit, v, set_speed, time_w, gear):
        g, lim = (np.ascontiguousarray(a, np.float32) for a in (grade, limit))
        nxt, tgt, m = ctypes.c_int32(-7), ctypes.c_float(-1.0), Meas()
        st = f(g.ctypes.data_as(f32), lim.ctypes.data_as(f32), v, set_speed, time_w, gear,
               ctypes.byref(nxt), ctypes.byref(tgt), ctypes.byref(m))
        return st, nxt.value, tgt.value, m

    m_ = s.mission("epa65")
    set_speed, time_w = float(np.float32(m_.set_speed)), float(np.float32(s.time_weight))
    seen = set()
    rng = np.random.default_rng(0)
    for i in range(0, m_.num_steps, 7):
        grade, limit = m_.horizon(i, k)
        hi, lo = band(limit, m_.set_speed, s.cfg.ecodrive, s.cfg.driver.decel_mps2)
        v = float(np.float32(rng.uniform(lo[0] - 1.0, hi[0])))
        gear = int(rng.integers(g_count))
        st, nxt, tgt, m = step_meas(grade, limit, v, set_speed, time_w, gear)
        ref = c.step(grade, limit, v, set_speed, time_w, gear)
        assert st == ref[0] and (st == 3 or (nxt, tgt) == ref[1:])
        assert (m.status, m.next_gear, m.target_speed) == (
            (st, nxt, tgt) if st in (0, 2) else (st, -1, 0.0))
        c_hi, c_lo = c.band(limit, set_speed)
        assert (m.band_hi, m.band_lo) == (c_hi[0], c_lo[0])
        if st != 3:  # the network ran: its logits and asked speed as PREFIX_first gives them
            st1, scores = c.first(grade, limit, v, set_speed, time_w, gear)
            assert st1 == 0 and list(m.score) == list(scores[:g_count])
            assert m.asked_speed == scores[g_count]
            assert (m.allowed >> nxt) & 1
        seen.add(st)
    assert {0} <= seen  # decisions of the network on this route
    grade, limit = m_.horizon(0, k)
    bad = grade.copy()
    bad[3] = np.nan
    st, nxt, tgt, m = step_meas(bad, limit, 20.0, set_speed, time_w, 1)
    assert (st, nxt, tgt) == (1, 1, 20.0)  # HELD: the gear kept, the speed held
    assert (m.status, m.next_gear, m.allowed, list(m.score)) == (1, -1, 0, [0.0] * g_count)
    st, nxt, tgt, m = step_meas(grade, np.zeros(k), 20.0, set_speed, time_w, 1)
    assert (st, nxt, tgt, m.status) == (3, -7, -1.0, 3)  # STANDBY: the outputs untouched
    assert f(None, None, 20.0, set_speed, time_w, 1, None, None, None) == -1  # ERR_ARG


def test_a2l_of_an_arm_build_passes_a2ltool_and_agrees_with_pya2ldb_and_the_elf(
        eco_model, tmp_path):
    _need_cross_tools()
    out = tmp_path / "arm"
    r = run_cli("ecogear-codegen", "--model", str(eco_model), "--target", "arm", "--out",
                str(out), "--build", "--a2l")
    assert r.returncode == 0, r.stderr
    a2l, elf = out / "ecogear.a2l", out / "build" / "ecogear_ecu_task"
    assert len(a2ltool_addresses(a2l, elf, tmp_path)) == 8
    import pya2l
    from pya2l import model

    db = pya2l.import_a2l(str(a2l), in_memory=True)
    fields = {f"{MEAS_SYMBOL}.{f.name}": f for f in struct_fields(elf, MEAS_SYMBOL)}
    seen = a2l_measurements(db)
    assert seen == {k: (f.address, f.datatype, f.count) for k, f in fields.items()}
    s = setup_of(json.loads((eco_model / "manifest.json").read_text()), eco_model, None)
    g = s.vehicle.num_gears
    assert seen["ecu_meas.score"][2] == g
    # the limits from the routine: its top speed and its gears, not fixed numbers
    limits = {m.name: (m.lowerLimit, m.upperLimit) for m in db.query(model.Measurement)}
    top = float(np.float32(s.vehicle.top_speed_mps))
    assert limits["ecu_meas.target_speed"] == pytest.approx((0.0, top), rel=1e-9)
    assert limits["ecu_meas.next_gear"] == (-1, g - 1)
    assert limits["ecu_meas.allowed"] == (0, 2 ** g - 1)
    assert limits["ecu_meas.status"] == (-2, 3)
    # the ECU task runs on the target with ecu_meas filled by every decision
    r = subprocess.run(["qemu-arm", "-cpu", "cortex-a15", str(elf)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and "ok" in r.stdout, r.stdout + r.stderr


def test_a2l_refuses_a_host_build(eco_model, tmp_path):
    r = run_cli("ecogear-codegen", "--model", str(eco_model), "--target", "host", "--out",
                str(tmp_path / "h"), "--build", "--a2l")
    assert r.returncode != 0 and "--a2l: needs a cross target" in r.stderr
    assert not (tmp_path / "h").exists()
