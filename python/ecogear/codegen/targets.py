"""The ECU classes ecogear generates and verifies C for: compiler, flags, binutils and the
emulator that runs the self-test and counts instructions. One table, read by codegen (the
CMake toolchain files), the benchmark and the tests."""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import EcogearError


@dataclass(frozen=True)
class Target:
    name: str
    description: str
    cc: str  # the GCC driver (host: the system's cc)
    tools: str  # binutils prefix: nm, size
    flags: str  # machine flags (CMAKE_C_FLAGS_INIT)
    emulator: tuple[str, ...]  # runs a program built for the target; () on the host
    toolchain: str | None = None  # OUT/cmake/<toolchain>, None on the host
    system: str = "Linux"  # CMAKE_SYSTEM_NAME
    processor: str = ""
    clang_triple: str = ""  # clang --target= for the same code (finds Debian's cross libc)
    bare_metal: bool = False

    @property
    def cross(self) -> bool:
        return self.toolchain is not None


TARGETS: dict[str, Target] = {t.name: t for t in (
    Target("host", "this machine (x86-64: SSE2 kernels)", "cc", "", "", ()),
    Target("arm", "ARM Cortex-A15, NEON-VFPv4, hard float (dSPACE MicroAutoBox III class)",
           "arm-linux-gnueabihf-gcc", "arm-linux-gnueabihf-",
           "-mcpu=cortex-a15 -mfpu=neon-vfpv4 -mfloat-abi=hard",
           ("qemu-arm", "-cpu", "cortex-a15"), "arm-cortex-a15.cmake", processor="armv7l",
           clang_triple="arm-linux-gnueabihf"),
    Target("aarch64", "ARM Cortex-A53, AArch64 NEON (NXP S32G / Renesas R-Car class)",
           "aarch64-linux-gnu-gcc", "aarch64-linux-gnu-", "-mcpu=cortex-a53",
           ("qemu-aarch64", "-cpu", "cortex-a53"), "aarch64-cortex-a53.cmake",
           processor="aarch64", clang_triple="aarch64-linux-gnu"),
)}

CROSS = tuple(name for name, t in TARGETS.items() if t.cross)


def target(name: str) -> Target:
    try:
        return TARGETS[name]
    except KeyError:
        raise EcogearError(f"--target: unknown target {name!r} "
                           f"(one of {', '.join(TARGETS)})") from None
