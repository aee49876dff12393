"""The integrity check (PREFIX_integrity, c_runtime/ecogear_crc32.h): single bit and byte
faults injected into the network's constant arrays of the built library, at the addresses its
ELF gives, are all detected; a failure latches, every decision then returns ERR_INTEGRITY and
holds the gear; the ECU task refuses to start on a corrupted image."""

from __future__ import annotations

import ctypes
import json
import os
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest

from ecogear.codegen.integrity import integrity_context

pytestmark = pytest.mark.slow  # the session's trained car and its host build

OK, ERR_INTEGRITY = 0, -2


def _regions(elf: Path, names: list[str]) -> list[tuple[str, int, int]]:
    """(name, file offset, size) of each named object of the ELF."""
    from elftools.elf.elffile import ELFFile

    out = []
    with open(elf, "rb") as fh:
        e = ELFFile(fh)
        symtab = e.get_section_by_name(".symtab")
        for name in names:
            sym = symtab.get_symbol_by_name(name)[0]
            addr, size = sym["st_value"], sym["st_size"]
            sec = e.get_section(sym["st_shndx"])
            assert sec["sh_type"] == "SHT_PROGBITS" and not sec["sh_flags"] & 1, name  # const
            out.append((name, sec["sh_offset"] + addr - sec["sh_addr"], size))
    return out


def _names(host: Path) -> list[str]:
    """The arrays the check covers, as the generator listed them (from its weights file)."""
    text = (host / "ecogear_controller.c").read_text()
    body = text.split("ecogear_integrity(void)", 1)[1].split("}", 1)[0]
    return [ln.split("*)", 1)[1].split(",", 1)[0] for ln in body.splitlines()
            if "ecogear_crc32_update" in ln]


def _faults(regions, count: int, rng) -> list[tuple[int, int]]:
    """count (file offset, xor byte) pairs: a random word of the regions (uniform over all
    their words), one bit of it for half of them, a whole random byte for the rest."""
    words = [(off + 4 * i) for _, off, size in regions for i in range(size // 4)]
    picks = rng.choice(len(words), size=count, replace=False)
    out = []
    for j, w in enumerate(picks):
        byte = words[w] + int(rng.integers(0, 4))
        mask = 1 << int(rng.integers(0, 8)) if j % 2 == 0 else int(rng.integers(1, 256))
        out.append((byte, mask))
    return out


def test_every_injected_weight_fault_is_detected_and_holds_the_gear(host, tmp_path):
    so = host / "build" / "libecogear_controller.so"
    names = _names(host)
    regions = _regions(so, names)
    covered = sum(size for _, _, size in regions)
    # the generator's reference is zlib's CRC-32 of exactly these bytes of the image
    image = so.read_bytes()
    crc = 0
    for _, off, size in regions:
        crc = zlib.crc32(image[off: off + size], crc)
    weights = (host / "ecogear_weights.c").read_text()
    assert f"ecogear_weights_crc32 = 0x{crc:08X}u" in weights
    assert CLibI(so).integrity() == OK
    rng = np.random.default_rng(0)
    faults = _faults(regions, 1200, rng)
    speed, accel = np.full(8, 15.0, np.float32), np.zeros(8, np.float32)
    detected = missed = 0
    for i, (off, mask) in enumerate(faults):
        data = bytearray(image)
        data[off] ^= mask
        lib_path = tmp_path / f"f{i}.so"
        lib_path.write_bytes(bytes(data))
        lib = CLibI(lib_path)
        # before the check the routine still decides: the latch is set by the check alone
        assert lib.step(speed, accel, 1)[0] >= 0
        if lib.integrity() == ERR_INTEGRITY:
            detected += 1
            assert lib.step(speed, accel, 1) == (ERR_INTEGRITY, 1)  # the gear held
            assert lib.step(speed, accel, 0) == (ERR_INTEGRITY, 0)
            assert lib.integrity() == ERR_INTEGRITY  # latched
        else:
            missed += 1
        lib_path.unlink()
    report = {"faults": len(faults), "detected": detected, "missed": missed,
              "bytes_covered": covered, "regions": names}
    print(json.dumps(report))
    assert len(faults) >= 1000 and missed == 0 and detected == len(faults)


def test_the_ecu_task_refuses_a_corrupted_image(host, tmp_path):
    """The host task links the library: the same task on a library with one flipped bit."""
    exe, so = host / "build" / "ecogear_ecu_task", host / "build" / "libecogear_controller.so"
    assert subprocess.run([str(exe)], capture_output=True, timeout=60).returncode == 0
    (_, off, size), = _regions(so, ["ecogear_w_out"])
    data = bytearray(so.read_bytes())
    data[off + size // 2] ^= 0x10
    (tmp_path / so.name).write_bytes(bytes(data))
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "LD_LIBRARY_PATH": str(tmp_path)})
    assert r.returncode == 2 and "integrity check failed at start-up" in r.stdout, r.stdout


def test_the_reference_crc_is_the_literals_crc():
    """integrity_context's CRC is zlib's over the float32 values the literals spell."""
    import struct

    ctx = {"prefix": "p", "G": 2, "hidden": [
        {"w_text": "    1.0f, -2.5f,\n    3e-05f, 0.0f,", "w_size": 4,
         "gear_bias_text": ["1.0f, 2.0f", "3.0f, 4.0f"], "n_pad": 2}],
        "w_out_text": ["0.5f, 0.25f"], "out_rows": 1, "last_in": 2, "b_out_text": "    -1.0f,",
        "has_b_first": False}
    got = integrity_context(ctx)
    want = zlib.crc32(struct.pack("<9f", 1.0, -2.5, 3e-05, 0.0, 1.0, 2.0, 3.0, 4.0, 0.5)
                      + struct.pack("<2f", 0.25, -1.0))
    assert got["weights_crc32"] == f"0x{want:08X}u"
    assert got["crc_regions"] == ["p_w0", "p_gear_bias0", "p_w_out", "p_b_out"]


def test_every_injected_fault_in_the_eco_drive_routine_is_detected(eco_model, eco_host,
                                                                   tmp_path):
    """The eco-drive routine's check: 1,000 faults in its weights on the host library; after
    a failure every decision is ERR_INTEGRITY with the gear and the speed held (the car's
    cruise control drives), and the closed-loop harness refuses to start on the image."""
    from ecogear.ecodrive.harness import EcoCLib

    so = eco_host / "build" / "libecogear_controller.so"
    regions = _regions(so, _names(eco_host))
    image = so.read_bytes()
    lib = EcoCLib(so)
    n = lib.horizon
    grade, limit = np.zeros(n, np.float32), np.full(n, 25.0, np.float32)
    set_speed, now = 80 / 3.6, 21.0
    assert lib.integrity() == OK and lib.step(grade, limit, now, set_speed, 0.0, 2)[0] >= 0
    detected = missed = 0
    for i, (off, mask) in enumerate(_faults(regions, 1000, np.random.default_rng(2))):
        data = bytearray(image)
        data[off] ^= mask
        path = tmp_path / f"libf{i}_controller.so"
        path.write_bytes(bytes(data))
        bad = EcoCLib(path, prefix="ecogear")
        if bad.integrity() == ERR_INTEGRITY:
            detected += 1
            assert bad.step(grade, limit, now, set_speed, 0.0, 2) == (ERR_INTEGRITY, 2, now)
            assert bad.first(grade, limit, now, set_speed, 0.0, 2)[0] == ERR_INTEGRITY
            assert bad.integrity() == ERR_INTEGRITY  # latched
        else:
            missed += 1
        path.unlink()
    print(json.dumps({"faults": detected + missed, "detected": detected, "missed": missed}))
    assert missed == 0 and detected == 1000
    # the closed-loop harness's start-up check (the ECU's) refuses the image
    from ecogear.codegen.ecodrive import setup_of
    from ecogear.ecodrive.harness import EcoCController
    from ecogear.errors import EcogearError
    from ecogear.nn.manifest import read_manifest

    data = bytearray(image)
    data[regions[0][1]] ^= 0x01
    (tmp_path / "libecogear_controller.so").write_bytes(bytes(data))
    s = setup_of(read_manifest(eco_model), eco_model)
    ctrl = EcoCController(tmp_path / "libecogear_controller.so", s, s.time_weight)
    with pytest.raises(EcogearError, match="integrity check failed"):
        ctrl.reset(s.mission(s.cfg.ecodrive.routes[0]))
    EcoCController(so, s, s.time_weight).reset(s.mission(s.cfg.ecodrive.routes[0]))


class CLibI:
    """The library's integrity check and flat-road step through ctypes."""

    def __init__(self, path: Path) -> None:
        self.lib = ctypes.CDLL(str(path))
        fp = ctypes.POINTER(ctypes.c_float)
        self.lib.ecogear_step.argtypes = [fp, fp, ctypes.c_int32, ctypes.POINTER(ctypes.c_int32)]
        self.fp = fp

    def integrity(self) -> int:
        return int(self.lib.ecogear_integrity())

    def step(self, speed: np.ndarray, accel: np.ndarray, gear: int) -> tuple[int, int]:
        nxt = ctypes.c_int32(-7)
        st = self.lib.ecogear_step(speed.ctypes.data_as(self.fp), accel.ctypes.data_as(self.fp),
                                   gear, ctypes.byref(nxt))
        return int(st), int(nxt.value)


def _inject_on_target(gen: Path, target: str, n: int, seed: int, work: Path) -> dict:
    """n faults into the constant words of gen's ECU task (statically linked: the weights are
    in its image), one per qemu run; the task must stop at its integrity check (exit 2)."""
    from ecogear.codegen.targets import TARGETS

    t = TARGETS[target]
    exe = gen / "build" / "ecogear_ecu_task"
    regions = _regions(exe, _names(gen))
    image = exe.read_bytes()
    ok = subprocess.run(t.command(str(exe)), capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and "ecu task:" in ok.stdout, ok.stdout + ok.stderr
    bad = work / "ecu_task"
    counts = {"detected": 0, "missed": 0, "crashed": 0}
    for off, mask in _faults(regions, n, np.random.default_rng(seed)):
        data = bytearray(image)
        data[off] ^= mask
        bad.write_bytes(bytes(data))
        bad.chmod(0o755)
        try:
            r = subprocess.run(t.command(str(bad)), capture_output=True, text=True, timeout=60)
            key = {2: "detected", 0: "missed"}.get(r.returncode, "crashed")
        except subprocess.TimeoutExpired:
            key = "crashed"
        counts[key] += 1
    print(target, json.dumps(counts))
    return counts


@pytest.mark.parametrize("target", ["arm", "aarch64", "cortex-m7"])
def test_injected_faults_are_detected_on_the_target(target, request, tmp_path):
    """The gear-only ECU task under qemu: 1,000 faults (half single bits, half bytes) on the
    A15 (the MicroAutoBox's core), 300 on the A53 and the M7 (ECOGEAR_FAULTS for more; 1,000
    on each measured in #27's closing note). A CRC-32 detects every error of up to 32
    adjacent bits, so a fault in a word it covers is caught by construction: the draws
    test that the task's check covers the constant words and stops it on the target."""
    from ecogear.codegen.targets import TARGETS

    gen = request.getfixturevalue(TARGETS[target].key)
    n = int(os.environ.get("ECOGEAR_FAULTS", 1000 if target == "arm" else 300))
    counts = _inject_on_target(gen, target, n, 1, tmp_path)
    assert counts == {"detected": n, "missed": 0, "crashed": 0}


def test_injected_faults_in_the_eco_drive_routine_are_detected_on_the_a15(eco_model,
                                                                          tmp_path_factory,
                                                                          tmp_path):
    """The eco-drive ECU task for the A15 under qemu, 300 faults (ECOGEAR_FAULTS for more):
    it stops at its start-up check."""
    from .conftest import _generate, _need_cross_tools

    _need_cross_tools()
    gen = _generate(eco_model, tmp_path_factory, "arm")
    n = int(os.environ.get("ECOGEAR_FAULTS", 300))
    counts = _inject_on_target(gen, "arm", n, 4, tmp_path)
    assert counts == {"detected": n, "missed": 0, "crashed": 0}
