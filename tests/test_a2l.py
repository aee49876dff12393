"""Calibration and measurement for a production ECU build (issue #20, the network's part):
PREFIX_step_meas fills the caller's PREFIX_meas; --calibration makes the shift margin and
the guard's limits run-time parameters in PREFIX_calibration (section .ecogear_cal); --a2l
describes both in an A2L read back by a2ltool and pya2ldb and checked against the ELF."""

import ctypes
import os
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ecogear.config import load_config
from ecogear.cycles import load_cycle
from ecogear.nn.artifacts import load_model
from ecogear.nn.decision import shielded_argmax, with_margin
from ecogear.nn.features import window_features
from ecogear.problem import CycleProblem
from ecogear.vehicle import Vehicle

from .conftest import run_cli

A2LTOOL = Path(sys.executable).parent / "a2ltool"
TOL = 1e-5  # C against PyTorch logits (as test_codegen)


def _gen(trained_model: Path, out: Path, target: str, *extra: str, **kw) -> Path:
    r = run_cli("ecogear-codegen", "--model", str(trained_model), "--target", target, "--out",
                str(out), "--build", *extra, **kw)
    assert r.returncode == 0, r.stderr
    return out


class Meas(ctypes.Structure):
    _fields_ = [("status", ctypes.c_int32), ("next_gear", ctypes.c_int32),
                ("score", ctypes.c_float * 2), ("allowed", ctypes.c_uint32),
                ("guard", ctypes.c_int32)]


def _step_meas(lib):
    fp = ctypes.POINTER(ctypes.c_float)
    f = lib.ecogear_step_meas
    f.argtypes = [fp, fp, fp, ctypes.c_int32, ctypes.POINTER(ctypes.c_int32),
                  ctypes.POINTER(Meas)]
    f.restype = ctypes.c_int32

    def call(speed, accel, grade, gear):
        arrs = [np.ascontiguousarray(a, np.float32) for a in (speed, accel, grade)]
        nxt, m = ctypes.c_int32(-7), Meas()
        st = f(*(a.ctypes.data_as(fp) for a in arrs), gear, ctypes.byref(nxt),
               ctypes.byref(m))
        return st, nxt.value, m
    return call


@pytest.fixture(scope="module")
def cal_host(trained_model, tmp_path_factory):
    """The network for the host with run-time calibration, built with -g (CMake takes CFLAGS
    from the environment), so its DWARF gives the calibration's fields."""
    return _gen(trained_model, tmp_path_factory.mktemp("cal") / "host", "host",
                "--calibration", env={**os.environ, "CFLAGS": "-g"})


def _nedc_windows(vehicle):
    p = CycleProblem(load_cycle("nedc"), vehicle, 8)
    return [p.window(t) for t in range(p.num_steps)]


def test_step_meas_measures_the_decision(trained_model, host):
    """status, next gear, the margin-raised first pair, the shield's allowed set and the
    guard's reason, against the plain step, the plan and the Python model."""
    cfg = load_config()
    vehicle = Vehicle(cfg)
    net, manifest = load_model(trained_model)
    margin = manifest["controller"]["shift_margin"]
    lib = ctypes.CDLL(str(host / "build" / "libecogear_controller.so"))
    step_meas = _step_meas(lib)
    from ecogear.harness import CLib

    c = CLib(host / "build" / "libecogear_controller.so")
    flat = np.zeros(8, np.float32)
    for w in _nedc_windows(vehicle)[::7]:
        for g in (0, 1):
            st, nxt, m = step_meas(w.speed_mps, w.accel_mps2, flat, g)
            assert (st, nxt) == c.step(w.speed_mps, w.accel_mps2, g)
            assert (m.status, m.next_gear) == (st, nxt) and m.guard == 0
            _, scores = c.plan(w.speed_mps, w.accel_mps2, g)
            first = np.asarray(scores, np.float32).reshape(-1)[:2]
            assert np.allclose(list(m.score), with_margin(first, g, margin), atol=1e-6)
            allowed = vehicle.step_table(np.array([w.speed_mps[0]], np.float64),
                                         np.array([w.accel_mps2[0]], np.float64)).allowed[0]
            assert m.allowed == sum(1 << k for k in range(2) if allowed[k])
    ok = np.full(8, 10.0, np.float32)
    for speed, accel, grade, reason in [
            (np.r_[ok[:7], np.nan], ok * 0, flat, 1), (ok, np.r_[ok[:7] * 0, 11.0], flat, 2),
            (ok, ok * 0, np.r_[flat[:7], 0.9], 3), (-ok, np.r_[ok[:7] * 0, 11.0], flat, 1)]:
        st, nxt, m = step_meas(speed, accel, grade, 1)
        assert (st, nxt, m.status, m.next_gear, m.guard) == (1, 1, 1, 1, reason)
        assert m.allowed == 0 and list(m.score) == [0.0, 0.0]
    st, nxt, m = step_meas(ok, ok * 0, flat, 5)
    assert (st, nxt, m.status) == (-1, -7, -1)
    f = lib.ecogear_step_meas
    assert f(None, None, None, 0, None, None) == -1  # no meas: ERR_ARG


def _patched(lib: Path, out: Path, field: str, value: float) -> Path:
    """A copy of the library with one calibration field changed in the image, at the
    address the ELF's symbol and DWARF give (as a calibration tool writes it)."""
    from elftools.elf.elffile import ELFFile

    from ecogear.codegen.a2l import struct_fields

    addr = next(f.address for f in struct_fields(lib, "ecogear_calibration")
                if f.name == field)
    data = bytearray(lib.read_bytes())
    with open(lib, "rb") as fh:
        sec = next(s for s in ELFFile(fh).iter_sections()
                   if s["sh_addr"] <= addr < s["sh_addr"] + s["sh_size"])
        assert sec.name == ".ecogear_cal", sec.name
        off = sec["sh_offset"] + addr - sec["sh_addr"]
    data[off:off + 4] = struct.pack("<f", value)
    out.write_bytes(data)
    return out


def test_a_calibrated_margin_changes_the_decisions_as_python_predicts(trained_model, cal_host,
                                                                      tmp_path):
    """The margin written into the image's .ecogear_cal: the C decides as the Python model
    with that margin on every NEDC window from both gears (but at near-ties of the logits),
    and differently from the trained margin on some of them."""
    from ecogear.harness import CLib

    cfg = load_config()
    vehicle = Vehicle(cfg)
    net, manifest = load_model(trained_model)
    trained = manifest["controller"]["shift_margin"]
    new = trained + 1.5
    so = cal_host / "build" / "libecogear_controller.so"
    lib = CLib(_patched(so, tmp_path / "libecogear_controller.so", "shift_margin", new))
    base = CLib(so)
    changed = 0
    for w in _nedc_windows(vehicle):
        allowed = vehicle.step_table(np.array([w.speed_mps[0]], np.float64),
                                     np.array([w.accel_mps2[0]], np.float64)).allowed[0]
        for g in (0, 1):
            x = window_features(w.speed_mps[None], w.accel_mps2[None], np.array([g]), net.spec)
            with torch.no_grad():
                z0 = net.logits(torch.from_numpy(x))[0].numpy()[0]
            z = with_margin(z0, g, new)
            st, gear = lib.step(w.speed_mps, w.accel_mps2, g)
            top = np.sort(z)
            if top[-1] - top[-2] >= TOL:
                assert gear == shielded_argmax(z, allowed), (w, g)
            changed += gear != base.step(w.speed_mps, w.accel_mps2, g)[1]
    assert changed > 0


def test_calibrated_guard_limit_holds_what_it_should(cal_host, tmp_path):
    """A lower top speed in the image: a window above it is HELD, below it is not."""
    from ecogear.harness import CLib

    so = cal_host / "build" / "libecogear_controller.so"
    lib = CLib(_patched(so, tmp_path / "libecogear_controller.so", "top_speed_mps", 20.0))
    zero = np.zeros(8, np.float32)
    assert lib.step(np.full(8, 19.5, np.float32), zero, 1)[0] != 1
    assert lib.step(np.full(8, 20.5, np.float32), zero, 1) == (1, 1)
    assert CLib(so).step(np.full(8, 20.5, np.float32), zero, 1)[0] != 1


def _addresses(text: str) -> dict[str, int]:
    return {m.group(1): int(m.group(2), 16) for m in re.finditer(
        r"/begin (?:MEASUREMENT|CHARACTERISTIC) (\S+) .*?(?:ECU_ADDRESS|VALUE) 0x([0-9A-F]+)",
        text, re.S)}


def test_a2l_of_an_arm_build_passes_a2ltool_and_agrees_with_pya2ldb_and_the_elf(arm_cal,
                                                                             tmp_path):
    from elftools.elf.elffile import ELFFile

    from ecogear.codegen.a2l import MEAS_SYMBOL, struct_fields

    out = arm_cal  # --calibration --a2l (--autosar)
    a2l, elf = out / "ecogear.a2l", out / "build" / "ecogear_ecu_task"
    r = subprocess.run([str(A2LTOOL), "--check", str(a2l)], capture_output=True, text=True)
    assert r.returncode == 0 and "No problems found" in r.stdout + r.stderr, r.stdout + r.stderr
    # after an address update from the ELF (a2ltool's own DWARF reader): the same addresses
    upd = tmp_path / "updated.a2l"
    r = subprocess.run([str(A2LTOOL), str(a2l), "--elffile", str(elf), "--update", "--output",
                        str(upd)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([str(A2LTOOL), "--check", str(upd)], capture_output=True, text=True)
    assert r.returncode == 0 and "No problems found" in r.stdout + r.stderr
    ours = _addresses(a2l.read_text())
    assert _addresses(upd.read_text()) == ours and len(ours) == 9
    # pya2ldb: every name, address, type and size, against the ELF
    import pya2l
    from pya2l import model

    db = pya2l.import_a2l(str(a2l), in_memory=True)
    fields = {f"{MEAS_SYMBOL}.{f.name}": f for f in struct_fields(elf, MEAS_SYMBOL)}
    fields |= {f"ecogear_calibration.{f.name}": f
               for f in struct_fields(elf, "ecogear_calibration")}
    seen = {}
    for m in db.query(model.Measurement).all():
        seen[m.name] = (m.ecu_address.address, m.datatype,
                        m.matrix_dim.numbers[0] if m.matrix_dim else 1)
    for c in db.query(model.Characteristic).all():
        layout = db.query(model.RecordLayout).filter(model.RecordLayout.name == c.deposit).one()
        seen[c.name] = (c.address, layout.fnc_values.datatype, 1)
    assert seen == {k: (f.address, f.datatype, f.count) for k, f in fields.items()}
    with open(elf, "rb") as fh:
        e = ELFFile(fh)
        sym = e.get_section_by_name(".symtab").get_symbol_by_name("ecogear_calibration")[0]
        cal = e.get_section_by_name(".ecogear_cal")
        assert cal["sh_addr"] <= sym["st_value"] < cal["sh_addr"] + cal["sh_size"]
        assert sym["st_size"] == 16
    assert seen["ecu_meas.score"][2] == 2


def test_a2l_refusals(trained_model, tmp_path):
    r = run_cli("ecogear-codegen", "--model", str(trained_model), "--target", "arm", "--out",
                str(tmp_path / "o"), "--a2l")
    assert r.returncode != 0 and "--a2l: needs --build" in r.stderr
    assert not (tmp_path / "o").exists()
    r = run_cli("ecogear-codegen", "--model", str(trained_model), "--target", "host", "--out",
                str(tmp_path / "h"), "--build", "--a2l")
    assert r.returncode != 0 and "--a2l: needs a cross target" in r.stderr
    assert not (tmp_path / "h").exists()
    r = run_cli("ecogear-codegen", "--controller", "dp", "--target", "host", "--out",
                str(tmp_path / "d"), "--calibration")
    assert r.returncode != 0 and "--calibration: the DP routine" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    shutil.rmtree(tmp_path / "d", ignore_errors=True)
