"""The cross targets beyond the Cortex-A15: the AArch64 build (NEON with FMLA) under
qemu-aarch64, the bare-metal Cortex-M7 (single-precision FPU, float shield) on qemu's
MPS2-AN500 board, and every target's generated sources (network and DP) built with clang
(`--target=` triples, so the code is not tied to GCC: the inline-asm loads are GCC-only and
clang takes their intrinsic fallback). Host/target agreement over every window is in
test_reliability; the tanh sweep per NEON path in test_tanh; the float DP in
test_dp_routine."""

import re
import subprocess
from pathlib import Path

import pytest

from ecogear.codegen.targets import CROSS, TARGETS

from .conftest import _need_cross_tools


def _run(target: str, exe: Path) -> subprocess.CompletedProcess:
    return subprocess.run(TARGETS[target].command(str(exe)), capture_output=True, text=True,
                          timeout=300)


def test_aarch64_selftest_and_ecu_task_under_qemu(aarch64):
    r = _run("aarch64", aarch64 / "build" / "ecogear_selftest")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 failures" in r.stdout
    r = _run("aarch64", aarch64 / "build" / "ecogear_ecu_task")
    assert r.returncode == 0 and "ecu task: 195 ticks" in r.stdout
    kind = subprocess.run(["file", str(aarch64 / "build" / "ecogear_selftest")],
                          capture_output=True, text=True).stdout
    assert "ARM aarch64" in kind


def test_aarch64_uses_the_a64_neon_kernels(aarch64):
    """The dense layers are FMLA by element fed by post-indexed four-register LD1s: the
    AArch32 path (VLDM) cannot assemble here, and the portable path has neither."""
    dis = subprocess.run(["aarch64-linux-gnu-objdump", "-d",
                          str(aarch64 / "build" / "libecogear_controller.a")],
                         capture_output=True, text=True, check=True).stdout
    # (loops: 128 in the object as built today, a 16-input block body is 64)
    assert len(re.findall(r"fmla\s+v\d+\.4s, v\d+\.4s, v\d+\.s\[\d\]", dis)) >= 64
    assert re.search(r"ld1\s+\{v\d+\.4s-v\d+\.4s\}, \[x\d+\], #64", dis)
    assert "fdiv\tv" in dis  # the tanh divides


def test_cortex_m7_selftest_ecu_task_and_memory(cortex_m7):
    """On the board; the float shield (no double arithmetic, no libgcc soft-float calls);
    fits 64 KiB of flash (.text+.rodata) and 4 KiB of RAM (.data+.bss+stack)."""
    from ecogear.bench.native import max_stack, sections

    b = cortex_m7 / "build"
    r = _run("cortex-m7", b / "ecogear_selftest")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 failures" in r.stdout
    r = _run("cortex-m7", b / "ecogear_ecu_task")
    assert r.returncode == 0 and "ecu task: 195 ticks" in r.stdout
    lib = b / "libecogear_controller.a"
    undefined = subprocess.run(["arm-none-eabi-nm", "-u", str(lib)], capture_output=True,
                               text=True, check=True).stdout
    assert "__aeabi_d" not in undefined and "sqrt" not in undefined, undefined
    sec = sections(lib, "cortex-m7")
    stack = max_stack(b, "ecogear")["step_path_bytes"]
    assert sec["text"] + sec["rodata"] <= 64 * 1024, sec
    assert sec["data"] + sec["bss"] + stack <= 4 * 1024, (sec, stack)


def test_cortex_m_kernels_and_an_fpv4_core(cortex_m7, tmp_path):
    """The M7 build runs the M-profile assembly: weights by VLDM in blocks of 8, VFMA, and the
    tanh clamped by VMINNM/VMAXNM. The same sources built for an FPv4 core (Cortex-M4F,
    without the M7 target's -DECOGEAR_FPV5) keep the assembly dense layers but take the C
    tanh, with no VMINNM (an FPv4 core would fault on it), and pass the self-test on qemu's
    MPS2-AN386 board (a Cortex-M4)."""
    dis = subprocess.run(["arm-none-eabi-objdump", "-d",
                          str(cortex_m7 / "build" / "libecogear_controller.a")],
                         capture_output=True, text=True, check=True).stdout
    assert len(re.findall(r"vldmia\s+r\d+!, \{s16-s23\}", dis)) >= 16
    assert len(re.findall(r"vfma\.f32\s+s\d+, s\d+, s\d+", dis)) >= 128
    assert "vminnm.f32" in dis and "vmaxnm.f32" in dis

    exe = tmp_path / "selftest_m4"
    cmd = ["arm-none-eabi-gcc", "-std=c99", "-O2", "-fno-math-errno", "-Wall", "-Wextra",
           "-Werror", "-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-mthumb",
           "--specs=rdimon.specs", "-T", str(cortex_m7 / "cmake" / "mps2-an500.ld"),
           str(cortex_m7 / "cmake" / "mps2-an500-startup.c"), f"-I{cortex_m7}",
           f"-I{cortex_m7 / 'runtime'}",
           *(str(cortex_m7 / f) for f in ("ecogear_selftest.c", "ecogear_controller.c",
                                          "ecogear_weights.c")), "-o", str(exe), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", str(exe)], capture_output=True,
                         text=True, check=True).stdout
    assert "vminnm" not in dis and "vmaxnm" not in dis
    assert re.search(r"vldmia\s+r\d+!, \{s16-s23\}", dis)
    r = subprocess.run(["qemu-system-arm", "-M", "mps2-an386", "-cpu", "cortex-m4",
                        "-nographic", "-monitor", "none", "-semihosting-config",
                        f"enable=on,target=native,arg={exe}", "-kernel", str(exe)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 failures" in r.stdout


def _clang(target: str, src: Path, out: Path, files: list[str]) -> Path:
    """clang compiles; on bare metal arm-none-eabi-gcc links (newlib and the board)."""
    from .conftest import target_cc

    t = TARGETS[target]
    cmd = ["clang", "-std=c99", "-O2", "-fno-math-errno", "-Wall", "-Wextra", "-Werror",
           f"-I{src}", f"-I{src / 'runtime'}"]
    exe = out / f"selftest_{target}"
    if t.bare_metal:
        newlib = "/usr/lib/arm-none-eabi/include"
        objs = []
        for f in files:
            obj = out / (Path(f).stem + ".o")
            # -fshort-enums: the AAPCS bare-metal enum size that arm-none-eabi-gcc uses
            subprocess.run(cmd + [f"--target={t.clang_triple}", *t.flags.split(),
                                  "-fshort-enums", "-isystem", newlib, "-c", str(src / f),
                                  "-o", str(obj)],
                           check=True, capture_output=True, text=True)
            objs.append(str(obj))
        subprocess.run(target_cc(target, src) + objs + ["-o", str(exe), "-lm"], check=True,
                       capture_output=True, text=True)
        return exe
    if t.cross:
        cmd += [f"--target={t.clang_triple}", *t.flags.split(), "-static"]
    subprocess.run(cmd + [str(src / f) for f in files] + ["-o", str(exe), "-lm"], check=True,
                   capture_output=True, text=True)
    return exe


@pytest.mark.parametrize("target", ["host", *CROSS])
def test_network_builds_and_passes_with_clang(target, host, tmp_path):
    exe = _clang(target, host, tmp_path, ["ecogear_selftest.c", "ecogear_controller.c",
                                          "ecogear_weights.c"])
    r = _run(target, exe) if target != "host" else subprocess.run(
        [str(exe)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 failures" in r.stdout


@pytest.mark.parametrize("target", ["host", *CROSS])
def test_dp_builds_and_passes_with_clang(target, dp_builds, tmp_path):
    exe = _clang(target, dp_builds["host"], tmp_path,
                 ["ecogear_selftest.c", "ecogear_controller.c"])
    r = _run(target, exe) if target != "host" else subprocess.run(
        [str(exe)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 failures" in r.stdout


def test_a_fault_on_the_m7_board_exits_and_a_hang_is_reported(cortex_m7, tmp_path):
    """The board's fault handler leaves through semihosting with a failure status at once
    (no spinning until a timeout); a program that never ends is killed by the exec-log
    reader's watchdog with a clear error."""
    import time

    from ecogear.bench.native import _trace
    from ecogear.errors import EcogearError

    from .conftest import target_cc

    progs = {"fault": "int main(void)\n{\n    __asm__ volatile(\"udf #0\");\n    return 0;\n}\n",
             "hang": "int main(void)\n{\n    for (;;) {\n    }\n}\n"}
    exes = {}
    for name, body in progs.items():
        src = tmp_path / f"{name}.c"
        src.write_text(body)
        exes[name] = tmp_path / name
        subprocess.run(target_cc("cortex-m7", cortex_m7) + [str(src), "-o", str(exes[name])],
                       check=True)
    t0 = time.monotonic()
    r = _run("cortex-m7", exes["fault"])
    assert r.returncode != 0 and time.monotonic() - t0 < 60
    with pytest.raises(EcogearError, match=r"no exit after 3 s \(hung, killed\)"):
        for _ in _trace(exes["hang"], [], "cortex-m7", timeout=3):
            pass


def test_neon_without_vfpv4_builds_and_passes_its_self_test(arm, tmp_path):
    """A Cortex-A9 (-mfpu=neon, no VFPv4: no vfmaq_f32) once failed to build ('inlining failed
    in call to vfmaq_f32'); the kernels take VMLA there, and the self-test passes under its
    qemu."""
    _need_cross_tools()
    cc = ["arm-linux-gnueabihf-gcc", "-std=c99", "-O2", "-fno-math-errno", "-mcpu=cortex-a9",
          "-mfpu=neon", "-mfloat-abi=hard", "-Wall", "-Wextra", "-Werror",
          f"-I{arm}", f"-I{arm / 'runtime'}"]
    exe = tmp_path / "selftest_a9"
    sources = [str(arm / f"ecogear_{n}.c") for n in ("controller", "weights", "selftest")]
    r = subprocess.run([*cc, "-static", *sources, "-lm", "-o", str(exe)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run(["qemu-arm", "-cpu", "cortex-a9", str(exe)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0 and " 0 failures" in r.stdout, r.stdout[-2000:]
