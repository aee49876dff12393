"""The eco-drive routine's run-time calibration (--calibration): the band above and below the
set speed, its floor, a shift margin and the input guard's limits in PREFIX_calibration
(section .ecogear_cal). Each written into the image as a calibration tool writes it: the C
decides as Python with the same band and margin on every window of the training routes, the
page is under its own CRC, the A2L gives each field's limits (the band only narrowed from
the trained one), and the AUTOSAR runnable reads it from its parameter port."""

from __future__ import annotations

import ctypes
import dataclasses
import os
import struct
import subprocess
import zlib

import numpy as np
import pytest
import torch

from ecogear.codegen.a2l import struct_fields
from ecogear.cycles import KMH
from ecogear.ecodrive.artifacts import load_eco_net
from ecogear.ecodrive.decide import decision
from ecogear.ecodrive.features import inputs
from ecogear.ecodrive.harness import F32P, EcoCLib
from ecogear.ecodrive.mission import band, has_authority
from ecogear.ecodrive.net import first_outputs

from .conftest import _need_cross_tools, run_cli
from .test_a2l import _file_offset, _patched, a2ltool_addresses
from .test_ecodrive_c import TOL_SPEED, _setup, _windows

pytestmark = pytest.mark.slow

STANDBY, HELD = 3, 1


@pytest.fixture(scope="module")
def cal_eco(eco_model, tmp_path_factory):
    """The quick eco-drive model for the host with --calibration --autosar, built with -g (its
    DWARF gives the page's fields)."""
    out = tmp_path_factory.mktemp("ecocal") / "host"
    r = run_cli("ecogear-codegen", "--model", str(eco_model), "--target", "host", "--out",
                str(out), "--build", "--calibration", "--autosar",
                env={**os.environ, "CFLAGS": "-g"})
    assert r.returncode == 0, r.stderr
    return out


def test_the_calibrated_routine_and_its_runnable_pass_their_self_tests(cal_eco):
    for exe in ("ecogear_selftest", "ecogear_swc_test"):
        r = subprocess.run([str(cal_eco / "build" / exe)], capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0 and " 0 failures" in r.stdout, r.stdout + r.stderr


def test_the_page_holds_the_trained_band_and_is_under_its_own_crc(eco_model, cal_eco, tmp_path):
    """The initial values are the trained band, no margin, and the generated guard; a field
    changed in the image fails PREFIX_integrity() until the page's CRC-32 is rewritten, then
    the routine decides with the new value (a top speed below the speed now holds)."""
    s = _setup(eco_model)
    e = s.cfg.ecodrive
    so = cal_eco / "build" / "libecogear_controller.so"
    fields = struct_fields(so, "ecogear_calibration")
    data = so.read_bytes()
    lo = fields[0].address
    start = _file_offset(so, lo)
    page = data[start:start + fields[-1].address + 4 - lo]
    values = {f.name: struct.unpack_from("<f", page, f.address - lo)[0] for f in fields}
    f32 = np.float32
    assert values == {"shift_margin": 0.0, "over_mps": f32(e.over_kmh * KMH),
                      "under_mps": f32(e.under_kmh * KMH),
                      "min_speed_mps": f32(e.min_speed_kmh * KMH),
                      "top_speed_mps": f32(s.vehicle.top_speed_mps), "max_grade": 0.5}
    (check,) = struct_fields(so, "ecogear_calibration_check")
    off = _file_offset(so, check.address)
    assert struct.unpack_from("<I", data, off)[0] == zlib.crc32(page)
    assert EcoCLib(so).integrity() == 0
    changed = _patched(so, tmp_path / "a" / so.name, "top_speed_mps", 10.0)
    m = s.mission(e.routes[0])
    grade, limit = m.horizon(0, s.horizon)
    limit = np.minimum(limit, np.float32(9.0))  # within the new guard
    v_set = float(np.float32(e.set_speed_kmh * KMH))
    lib = EcoCLib(changed)
    assert lib.step(grade, limit, 12.0, v_set, 0.0, 2)[:2] == (HELD, 2)  # above the new top
    assert lib.integrity() == -2
    data = bytearray(changed.read_bytes())
    page = bytes(data[start:start + len(page)])
    fixed = _patched(changed, tmp_path / "b" / so.name, "crc32", zlib.crc32(page),
                     "ecogear_calibration_check", "<I")
    lib = EcoCLib(fixed)
    assert lib.integrity() == 0
    assert lib.step(grade, limit, 12.0, v_set, 0.0, 2)[:2] == (HELD, 2)
    assert EcoCLib(so).step(grade, limit, 12.0, v_set, 0.0, 2)[0] != HELD


# the band above and below the set speed as fractions of the trained, the floor raised to
# this fraction of the band below the set speed (0: the trained floor), and a margin
CALIBRATIONS = {
    "band halved": (0.5, 0.5, 0.0, 0.0),
    "floor raised into the band": (1.0, 1.0, 0.5, 0.0),
    "margin +1.5": (1.0, 1.0, 0.0, 1.5),
    "margin -1.5, band narrowed": (0.6, 0.8, 0.0, -1.5),
}


@pytest.mark.parametrize("name", CALIBRATIONS)
def test_a_calibrated_band_floor_and_margin_decide_as_python(name, eco_model, cal_eco,
                                                             tmp_path):
    """Written into the image: on every window of the training routes (along cruise
    control's and the network's trajectory, from its gear or a neighbour) the C is STANDBY
    where Python has no authority and otherwise decides as Python with that band and
    margin: the same gear (bar near-ties of the margin-shifted logits), the target speed
    within TOL_SPEED and never above the narrowed band; and it decides differently from the
    trained calibration somewhere."""
    s = _setup(eco_model)
    e = s.cfg.ecodrive
    over, under, floor, margin = CALIBRATIONS[name]
    # (the trained floor lies below the set speed's band: only a floor within it binds)
    cal = dataclasses.replace(e, over_kmh=e.over_kmh * over, under_kmh=e.under_kmh * under,
                              min_speed_kmh=e.set_speed_kmh - floor * e.under_kmh if floor
                              else e.min_speed_kmh)
    so = cal_eco / "build" / "libecogear_controller.so"
    path = so
    for i, (field, v) in enumerate((("over_mps", cal.over_kmh * KMH),
                                    ("under_mps", cal.under_kmh * KMH),
                                    ("min_speed_mps", cal.min_speed_kmh * KMH),
                                    ("shift_margin", margin))):
        path = _patched(path, tmp_path / str(i) / so.name, field, float(np.float32(v)))
    lib, base = EcoCLib(path), EcoCLib(so)
    net = load_eco_net(eco_model, s.cfg)
    torch.set_num_threads(1)
    v_set = float(np.float32(e.set_speed_kmh * KMH))
    lam = float(np.float32(s.time_weight))
    decel = s.cfg.driver.decel_mps2
    # every other window from a neighbouring gear (down, from the first gear up): a margin
    # for the current gear then matters both ways (on its own trajectory the network rarely
    # wants to leave its gear)
    g_count = s.vehicle.num_gears
    ws = [(gr, lim, v, gear if j % 2 == 0 else gear - 1 if gear > 0 else gear + 1)
          for j, (gr, lim, v, gear) in enumerate(_windows(s, net))]
    bands = [band(w[1], v_set, cal, decel) for w in ws]
    x = inputs(np.stack([w[0] for w in ws]), np.stack([b[0] for b in bands]),
               [w[2] for w in ws], np.full(len(ws), v_set), np.full(len(ws), lam),
               [w[3] for w in ws], g_count)
    outs = first_outputs(net, x)
    counts = {"standby": 0, "near": 0, "decided": 0, "changed": 0}
    worst = 0.0
    for (grade, limit, v0, gear), (hi, lo), out in zip(ws, bands, outs, strict=True):
        st, g, v = lib.step(grade, limit, v0, v_set, lam, gear)
        counts["changed"] += (st, g, v) != base.step(grade, limit, v0, v_set, lam, gear)
        if not has_authority(float(hi[0]), cal):
            assert st == STANDBY
            counts["standby"] += 1
            continue
        assert st in (0, 2)
        d = decision(s.model, out, float(hi[0]), float(lo[0]), v0, float(grade[0]), margin,
                     gear)
        if d.margin < 1e-4:
            counts["near"] += 1
            continue
        counts["decided"] += 1
        assert g == d.gear
        worst = max(worst, abs(v - d.speed))
        assert v <= hi[0] + TOL_SPEED
    print(name, counts, f"worst speed {worst:.2e} m/s")
    assert worst <= TOL_SPEED and counts["decided"] > 300 and counts["changed"] > 0


def test_step_cal_takes_the_callers_calibration(eco_model, cal_eco):
    """PREFIX_step_cal with a caller's page equal to the image's decides as PREFIX_step; NULL
    is ERR_ARG; a caller's top speed below the speed now holds."""
    s = _setup(eco_model)
    so = cal_eco / "build" / "libecogear_controller.so"
    lib = EcoCLib(so)
    names = [f.name for f in struct_fields(so, "ecogear_calibration")]
    Cal = type("EcoCal", (ctypes.Structure,), {"_fields_": [(n, ctypes.c_float)
                                                           for n in names]})
    own = Cal.in_dll(lib.lib, "ecogear_calibration")
    f = lib.lib.ecogear_step_cal
    i32 = ctypes.c_int32
    f.argtypes = [F32P, F32P, ctypes.c_float, ctypes.c_float, ctypes.c_float, i32,
                  ctypes.POINTER(i32), F32P, ctypes.c_void_p, ctypes.POINTER(Cal)]
    f.restype = ctypes.c_int
    m = s.mission(s.cfg.ecodrive.routes[0])
    v_set = float(np.float32(s.cfg.ecodrive.set_speed_kmh * KMH))
    lam = float(np.float32(s.time_weight))

    def call(grade, limit, v0, gear, cal):
        g, lim = (np.ascontiguousarray(a, np.float32) for a in (grade, limit))
        nxt, tgt = i32(-7), ctypes.c_float(-1.0)
        st = f(g.ctypes.data_as(F32P), lim.ctypes.data_as(F32P), v0, v_set, lam, gear,
               ctypes.byref(nxt), ctypes.byref(tgt), None, cal)
        return st, nxt.value, tgt.value

    mine = Cal(**{n: getattr(own, n) for n in names})
    for i in range(0, m.num_steps, 11):
        grade, limit = m.horizon(i, s.horizon)
        v0 = float(np.float32(min(max(m.limit[i], 14.0), 24.0)))
        st, g, v = call(grade, limit, v0, 3, ctypes.byref(mine))
        ref = lib.step(grade, limit, v0, v_set, lam, 3)
        assert st == ref[0] and (st == STANDBY or (g, v) == ref[1:])
    grade, limit = m.horizon(0, s.horizon)
    assert call(grade, limit, 20.0, 3, None)[0] == -1
    mine.top_speed_mps = 15.0
    assert call(grade, np.minimum(limit, 14.0), 20.0, 3, ctypes.byref(mine)) == (HELD, 3, 20.0)


def test_the_a2l_gives_each_calibration_fields_limits(eco_model, tmp_path):
    """The A15 build with --calibration --a2l: a2ltool checks it and its update from the ELF;
    the band may only be narrowed (0 to the trained), the floor only raised (the trained to
    the top speed), the guard only narrowed, the page's CRC word is a characteristic."""
    import re

    _need_cross_tools()
    out = tmp_path / "arm"
    r = run_cli("ecogear-codegen", "--model", str(eco_model), "--target", "arm", "--out",
                str(out), "--build", "--calibration", "--a2l")
    assert r.returncode == 0, r.stderr
    a2l, elf = out / "ecogear.a2l", out / "build" / "ecogear_ecu_task"
    seen = a2ltool_addresses(a2l, elf, tmp_path)
    cal = {f"ecogear_calibration.{f.name}": f.address
           for f in struct_fields(elf, "ecogear_calibration")}
    check = {f"ecogear_calibration_check.{f.name}": f.address
             for f in struct_fields(elf, "ecogear_calibration_check")}
    assert {k: seen[k] for k in [*cal, *check]} == cal | check
    s = _setup(eco_model)
    e, top = s.cfg.ecodrive, float(np.float32(s.vehicle.top_speed_mps))
    text = a2l.read_text()

    def limits(name):
        m = re.search(rf"CHARACTERISTIC ecogear_calibration.{name} .*?FLOAT32_IEEE 0 \S+ "
                      r"(\S+) (\S+)", text, re.S)
        return float(m.group(1)), float(m.group(2))

    f32 = np.float32
    assert limits("over_mps") == pytest.approx((0.0, f32(e.over_kmh * KMH)), rel=1e-7)
    assert limits("under_mps") == pytest.approx((0.0, f32(e.under_kmh * KMH)), rel=1e-7)
    assert limits("min_speed_mps") == pytest.approx((f32(e.min_speed_kmh * KMH), top),
                                                    rel=1e-7)
    assert limits("top_speed_mps") == pytest.approx((0.0, top), rel=1e-7)
    assert limits("max_grade") == (0.0, 0.5)
    assert limits("shift_margin") == (-100.0, 100.0)
    r = subprocess.run(["qemu-arm", "-cpu", "cortex-a15", str(elf)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and "ok" in r.stdout, r.stdout + r.stderr
