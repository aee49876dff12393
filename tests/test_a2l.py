"""Calibration and measurement for a production ECU build (issue #20, the network's part):
PREFIX_step_meas fills the caller's PREFIX_meas; --calibration makes the shift margin and
the guard's limits run-time parameters in PREFIX_calibration (section .ecogear_cal); --a2l
describes both in an A2L read back by a2ltool and pya2ldb and checked against the ELF."""

import ctypes
import json
import os
import re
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
# a 3-gear car with a 3 s minimum dwell (the DP's dwell states: 3)
DWELL_TOML = ("[vehicle]\ngear_ratios = [4.2, 2.5, 1.6]\n"
              "[problem]\nmin_dwell_s = 3.0\nshift_cost_j = 800.0\n")
TOL = 1e-5  # C against PyTorch logits (as test_codegen)


def _gen(trained_model: Path, out: Path, target: str, *extra: str, **kw) -> Path:
    r = run_cli("ecogear-codegen", "--model", str(trained_model), "--target", target, "--out",
                str(out), "--build", *extra, **kw)
    assert r.returncode == 0, r.stderr
    return out


def _meas_type(gears: int) -> type:
    """PREFIX_meas of a routine with `gears` gears, as ctypes lays it out."""
    return type(f"Meas{gears}", (ctypes.Structure,), {"_fields_": [
        ("status", ctypes.c_int32), ("next_gear", ctypes.c_int32),
        ("score", ctypes.c_float * gears), ("allowed", ctypes.c_uint32),
        ("guard", ctypes.c_int32)]})


def _step_meas(lib, gears: int = 2):
    Meas = _meas_type(gears)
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


def _patched(lib: Path, out: Path, field: str, value: float, symbol: str = "ecogear_calibration",
             fmt: str = "<f") -> Path:
    """A copy of the library with one calibration field changed in the image, at the
    address the ELF's symbol and DWARF give (as a calibration tool writes it)."""
    from ecogear.codegen.a2l import struct_fields

    addr = next(f.address for f in struct_fields(lib, symbol) if f.name == field)
    data = bytearray(lib.read_bytes())
    off = _file_offset(lib, addr, ".ecogear_cal")
    data[off:off + 4] = struct.pack(fmt, value)
    out.parent.mkdir(parents=True, exist_ok=True)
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


@pytest.mark.slow  # cal_host trains through the session's model
def test_the_calibration_page_is_under_its_own_crc(cal_host, tmp_path):
    """A parameter changed in the image fails PREFIX_integrity() until the page's CRC-32 is
    rewritten as a calibration tool does (zlib's over the page's bytes); then the check
    passes and the routine decides with the new value."""
    import zlib

    from ecogear.codegen.a2l import struct_fields
    from ecogear.harness import CLib

    so = cal_host / "build" / "libecogear_controller.so"
    assert ctypes.CDLL(str(so)).ecogear_integrity() == 0
    changed = _patched(so, tmp_path / "a" / so.name, "top_speed_mps", 20.0)
    assert ctypes.CDLL(str(changed)).ecogear_integrity() == -2  # ERR_INTEGRITY
    fields = struct_fields(changed, "ecogear_calibration")
    lo, hi = fields[0].address, fields[-1].address + 4
    data = changed.read_bytes()
    (check,) = struct_fields(changed, "ecogear_calibration_check")
    top = next(f for f in fields if f.name == "top_speed_mps")
    start = _file_offset(changed, lo)
    page = data[start:start + (hi - lo)]
    assert struct.unpack_from("<f", page, top.address - lo)[0] == 20.0
    fixed = _patched(changed, tmp_path / "b" / so.name, "crc32", zlib.crc32(page),
                     "ecogear_calibration_check", "<I")
    lib = ctypes.CDLL(str(fixed))
    assert lib.ecogear_integrity() == 0
    assert CLib(fixed).step(np.full(8, 20.5, np.float32), np.zeros(8, np.float32), 1) == (1, 1)
    assert check.datatype == "ULONG"


def _file_offset(lib: Path, addr: int, section: str = ".ecogear_cal") -> int:
    """Where the byte at `addr` lies in the ELF file (it must lie in `section`)."""
    from elftools.elf.elffile import ELFFile

    with open(lib, "rb") as fh:
        sec = next(s for s in ELFFile(fh).iter_sections()
                   if s["sh_addr"] <= addr < s["sh_addr"] + s["sh_size"])
        assert sec.name == section, sec.name
        return sec["sh_offset"] + addr - sec["sh_addr"]


def _addresses(text: str) -> dict[str, int]:
    return {m.group(1): int(m.group(2), 16) for m in re.finditer(
        r"/begin (?:MEASUREMENT|CHARACTERISTIC) (\S+) .*?(?:ECU_ADDRESS|VALUE) 0x([0-9A-F]+)",
        text, re.S)}


def a2ltool_addresses(a2l: Path, elf: Path, tmp_path: Path) -> dict[str, int]:
    """The A2L's addresses, after `a2ltool --check` finds no problem in it and in its update
    from the ELF (a2ltool's own DWARF reader), which must leave every address as it was."""
    r = subprocess.run([str(A2LTOOL), "--check", str(a2l)], capture_output=True, text=True)
    assert r.returncode == 0 and "No problems found" in r.stdout + r.stderr, r.stdout + r.stderr
    upd = tmp_path / "updated.a2l"
    r = subprocess.run([str(A2LTOOL), str(a2l), "--elffile", str(elf), "--update", "--output",
                        str(upd)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([str(A2LTOOL), "--check", str(upd)], capture_output=True, text=True)
    assert r.returncode == 0 and "No problems found" in r.stdout + r.stderr
    ours = _addresses(a2l.read_text())
    assert _addresses(upd.read_text()) == ours
    return ours


def a2l_measurements(db) -> dict[str, tuple[int, str, int]]:
    """pya2ldb's MEASUREMENTs: name -> (address, datatype, array size)."""
    from pya2l import model

    return {m.name: (m.ecu_address.address, m.datatype,
                     m.matrix_dim.numbers[0] if m.matrix_dim else 1)
            for m in db.query(model.Measurement).all()}


@pytest.fixture(scope="module")
def dwell_config(tmp_path_factory) -> Path:
    cfg = tmp_path_factory.mktemp("dwell") / "dwell.toml"
    cfg.write_text(DWELL_TOML)
    return cfg


@pytest.mark.slow  # builds (the DP's) or uses arm_cal through getfixturevalue
@pytest.mark.parametrize("controller", ["nn", "dp"])
def test_a2l_of_an_arm_build_passes_a2ltool_and_agrees_with_pya2ldb_and_the_elf(
        controller, request, dwell_config, tmp_path):
    """The network's (--calibration --a2l --autosar, the session's arm_cal) and the DP's of
    a 3-gear car with a 3 s dwell (--calibration --a2l)."""
    from elftools.elf.elffile import ELFFile

    from ecogear.codegen.a2l import MEAS_SYMBOL, struct_fields

    if controller == "nn":
        out, gears, cal_size = request.getfixturevalue("arm_cal"), 2, 16
    else:
        out, gears, cal_size = tmp_path / "dp", 3, 20
        r = run_cli("ecogear-codegen", "--controller", "dp", "--config", str(dwell_config),
                    "--target", "arm", "--out", str(out), "--build", "--calibration", "--a2l")
        assert r.returncode == 0, r.stderr
    a2l, elf = out / "ecogear.a2l", out / "build" / "ecogear_ecu_task"
    ours = a2ltool_addresses(a2l, elf, tmp_path)
    # the measurement's 5, the page's fields and its CRC word
    assert len(ours) == 5 + cal_size // 4 + 1
    # pya2ldb: every name, address, type and size, against the ELF
    import pya2l
    from pya2l import model

    db = pya2l.import_a2l(str(a2l), in_memory=True)
    fields = {f"{MEAS_SYMBOL}.{f.name}": f for f in struct_fields(elf, MEAS_SYMBOL)}
    fields |= {f"ecogear_calibration.{f.name}": f
               for f in struct_fields(elf, "ecogear_calibration")}
    fields |= {f"ecogear_calibration_check.{f.name}": f
               for f in struct_fields(elf, "ecogear_calibration_check")}
    seen = a2l_measurements(db)
    for c in db.query(model.Characteristic).all():
        layout = db.query(model.RecordLayout).filter(model.RecordLayout.name == c.deposit).one()
        seen[c.name] = (c.address, layout.fnc_values.datatype, 1)
    assert seen == {k: (f.address, f.datatype, f.count) for k, f in fields.items()}
    with open(elf, "rb") as fh:
        e = ELFFile(fh)
        sym = e.get_section_by_name(".symtab").get_symbol_by_name("ecogear_calibration")[0]
        cal = e.get_section_by_name(".ecogear_cal")
        assert cal["sh_addr"] <= sym["st_value"] < cal["sh_addr"] + cal["sh_size"]
        assert sym["st_size"] == cal_size
    assert seen["ecu_meas.score"][2] == gears
    if controller == "dp":  # the dwell's upper limit: the dwell states generated
        assert re.search(r"CHARACTERISTIC ecogear_calibration.dwell_steps .*?SLONG 0 CM_STEPS "
                         r"0 3\n", a2l.read_text(), re.S)
    # the guard's upper limits: the values generated (the vehicle's top speed, the config's
    # acceleration and grade limits), not fixed numbers a guard could be widened to
    stamp = json.loads((out / ".ecogear-codegen.json").read_text())
    cfg = load_config(str(dwell_config)) if controller == "dp" else load_config()
    want = {"top_speed_mps": float(np.float32(Vehicle(cfg).top_speed_mps)),
            "max_accel_mps2": cfg.codegen.max_accel_mps2}
    for name, value in want.items():
        hi = stamp["cal_upper"][name]
        assert hi == pytest.approx(value, rel=1e-6), name
        m = re.search(rf"CHARACTERISTIC ecogear_calibration.{name} .*?FLOAT32_IEEE 0 \S+ "
                      r"(\S+) (\S+)\n", a2l.read_text(), re.S)
        assert m and float(m[1]) == 0 and float(m[2]) == pytest.approx(hi, rel=1e-9), name


@pytest.mark.slow
def test_the_predictor_guards_with_the_calibrated_limits(tmp_path):
    """A DP for the decay preview with --calibration: a top speed of 20 m/s written into the
    image holds a measured speed of 25 m/s in PREFIX_predict (it once read the generated
    limit there and predicted on)."""
    cfg = tmp_path / "decay.toml"
    cfg.write_text('[preview]\nmodel = "decay"\n')
    out = tmp_path / "host"
    r = run_cli("ecogear-codegen", "--controller", "dp", "--config", str(cfg), "--target",
                "host", "--out", str(out), "--build", "--calibration",
                env={**os.environ, "CFLAGS": "-g"})  # the DWARF the patch finds the field by
    assert r.returncode == 0, r.stderr
    so = out / "build" / "libecogear_controller.so"
    speed, accel = (ctypes.c_float * 8)(), (ctypes.c_float * 8)()

    def predict(lib: Path, v: float) -> int:
        return ctypes.CDLL(str(lib)).ecogear_predict(ctypes.c_float(v), ctypes.c_float(0.0),
                                                     speed, accel)

    low = _patched(so, tmp_path / "libecogear_controller.so", "top_speed_mps", 20.0)
    assert predict(so, 25.0) == 0 and predict(low, 19.0) == 0  # OK
    assert predict(low, 25.0) == 1  # HELD


def test_a2l_refusals(trained_model, tmp_path):
    r = run_cli("ecogear-codegen", "--model", str(trained_model), "--target", "arm", "--out",
                str(tmp_path / "o"), "--a2l")
    assert r.returncode != 0 and "--a2l: needs --build" in r.stderr
    assert not (tmp_path / "o").exists()
    r = run_cli("ecogear-codegen", "--model", str(trained_model), "--target", "host", "--out",
                str(tmp_path / "h"), "--build", "--a2l")
    assert r.returncode != 0 and "--a2l: needs a cross target" in r.stderr
    assert not (tmp_path / "h").exists()



@pytest.fixture(scope="module")
def dp_cal_host(dwell_config, tmp_path_factory):
    """The DP routine of the 3-gear dwell car for the host with run-time calibration, -g."""
    out = tmp_path_factory.mktemp("dpcal") / "host"
    r = run_cli("ecogear-codegen", "--controller", "dp", "--config", str(dwell_config),
                "--target", "host", "--out", str(out), "--build", "--calibration",
                env={**os.environ, "CFLAGS": "-g"})
    assert r.returncode == 0, r.stderr
    return out


def _first_costs(energy, allowed, gear: int, costs) -> list[float]:
    """The cost of the best plan whose first gear is g, free to shift (inf: none), as the
    Python DP gives it (ecogear.codegen.dp.first_gear_margin's terms)."""
    from ecogear.solvers.dp import solve_dp

    d = max(costs.dwell_steps, 1)
    out = []
    for first in range(energy.shape[1]):
        if not allowed[0, first]:
            out.append(float("inf"))
            continue
        nxt = d if first == gear else 1  # held d steps before: free to shift
        rest = solve_dp(energy[1:], allowed[1:], first, costs, nxt)[1]
        out.append(energy[0, first] + rest + (costs.shift_cost_j if first != gear else 0.0))
    return out


@pytest.mark.slow
def test_dp_step_meas_measures_the_plan(dp_cal_host, dwell_config):
    """The DP's measurement: status and gear as its plain step, score[g] the cost of the best
    plan that starts in g as the Python DP computes it (FLT_MAX where none), the feasible
    gears at step 0 and the guard's reason."""
    from ecogear.harness import CLib
    from ecogear.problem import costs_from

    cfg = load_config(str(dwell_config))
    vehicle, costs = Vehicle(cfg), costs_from(cfg)
    so = dp_cal_host / "build" / "libecogear_controller.so"
    step_meas, c = _step_meas(ctypes.CDLL(str(so)), 3), CLib(so)
    flat = np.zeros(8, np.float32)
    seen_inf = 0
    for w in _nedc_windows(vehicle)[::5]:
        t = vehicle.step_table(w.speed_mps.astype(np.float32).astype(np.float64),
                               w.accel_mps2.astype(np.float32).astype(np.float64))
        for g in range(3):
            st, nxt, m = step_meas(w.speed_mps, w.accel_mps2, flat, g)
            assert (st, nxt) == c.step(w.speed_mps, w.accel_mps2, g)
            assert (m.status, m.next_gear, m.guard) == (st, nxt, 0)
            want = _first_costs(t.energy_j, t.allowed, g, costs)
            for got, ref in zip(m.score, want, strict=True):
                if np.isinf(ref):
                    assert got == np.finfo(np.float32).max
                    seen_inf += 1
                else:
                    assert got == pytest.approx(ref, rel=1e-6, abs=1e-3)
            assert m.allowed == sum(1 << k for k in range(3) if t.allowed[0, k])
    assert seen_inf > 0
    ok = np.full(8, 10.0, np.float32)
    st, nxt, m = step_meas(ok, np.r_[ok[:7] * 0, 11.0], flat, 2)
    assert (st, nxt, m.status, m.guard, m.allowed) == (1, 2, 1, 2, 0)


@pytest.mark.slow
def test_dp_calibrated_shift_cost_and_dwell_plan_as_the_python_dp(dp_cal_host, dwell_config,
                                                                  tmp_path):
    """A shift cost of 20 kJ and a dwell of 2 steps written into the image: PREFIX_dp_solve
    plans as the Python DP with those costs, from held counts 1 and 2, on every 3rd NEDC
    window from every gear, and otherwise than the configured costs on some; a dwell beyond
    the generated states (7) acts as the generated 3."""
    import dataclasses

    from ecogear.harness import CLib
    from ecogear.problem import costs_from
    from ecogear.solvers.dp import solve_dp

    cfg = load_config(str(dwell_config))
    vehicle, base_costs = Vehicle(cfg), costs_from(cfg)
    so = dp_cal_host / "build" / "libecogear_controller.so"
    one = _patched(so, tmp_path / "a.so", "shift_cost_j", 20000.0)
    lib = CLib(_patched(one, tmp_path / "libecogear_controller.so", "dwell_steps", 2,
                        fmt="<i"))
    (tmp_path / "w").mkdir()
    wide = CLib(_patched(so, tmp_path / "w" / "libecogear_controller.so", "dwell_steps", 7,
                         fmt="<i"))
    base = CLib(so)
    costs = dataclasses.replace(base_costs, shift_cost_j=20000.0, dwell_steps=2)
    differ = 0
    for w in _nedc_windows(vehicle)[::3]:
        t = vehicle.step_table(w.speed_mps.astype(np.float32).astype(np.float64),
                               w.accel_mps2.astype(np.float32).astype(np.float64))
        for g in range(3):
            for held in (1, 2):
                st, plan, obj = lib.dp_solve(w.speed_mps, w.accel_mps2, g, held)
                ref_plan, ref_obj = solve_dp(t.energy_j, t.allowed, g, costs, held)
                assert st == 0 and obj == pytest.approx(ref_obj, rel=1e-12, abs=1e-9)
                assert list(plan) == list(ref_plan)
                differ += list(plan) != list(base.dp_solve(w.speed_mps, w.accel_mps2, g,
                                                           held)[1])
            _, wp, wo = wide.dp_solve(w.speed_mps, w.accel_mps2, g, 1)
            _, bp, bo = base.dp_solve(w.speed_mps, w.accel_mps2, g, 1)
            assert list(wp) == list(bp) and wo == bo
    assert differ > 0
