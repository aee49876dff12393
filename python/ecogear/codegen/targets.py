"""The ECU classes ecogear generates and verifies C for: compiler, flags, binutils and the
emulator that runs the self-test and counts instructions. One table, read by codegen (the
CMake toolchain files), the benchmark and the tests."""

from __future__ import annotations

from collections.abc import Sequence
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
    bare_metal: bool = False  # emulator: a qemu-system board with semihosting, not qemu-user

    @property
    def cross(self) -> bool:
        return self.toolchain is not None

    @property
    def key(self) -> str:
        """The name as an identifier (benchmark methods c_KEY, dp_KEY; fixtures)."""
        return self.name.replace("-", "_")

    def command(self, exe: str, args: Sequence[str] = (),
                qemu_opts: Sequence[str] = ()) -> list[str]:
        """The command that runs `exe args` for this target. qemu-user takes the program's
        arguments after it; a bare-metal board gets them by semihosting (argv[0] first) and
        returns the program's exit status. qemu_opts: e.g. the exec log options."""
        if not self.emulator:
            return [exe, *args]
        if not self.bare_metal:
            return [*self.emulator, *qemu_opts, exe, *args]
        argv = ",".join(f"arg={a}" for a in (exe, *args))
        return [*self.emulator, "-semihosting-config", f"enable=on,target=native,{argv}",
                *qemu_opts, "-kernel", exe]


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
    # -DECOGEAR_FPV5: the FPU is FPv5 (VMINNM), which GCC does not say (ecogear_kernels.h).
    # Bare metal under qemu's MPS2-AN500 board (Cortex-M7; 4 MiB SSRAM at 0 for code, 4 MiB
    # at 0x20000000 for data), newlib with semihosting (rdimon) for the test programs' I/O.
    Target("cortex-m7", "ARM Cortex-M7, single-precision FPU, bare metal (NXP S32K3 class)",
           "arm-none-eabi-gcc", "arm-none-eabi-",
           "-mcpu=cortex-m7 -mfpu=fpv5-sp-d16 -mfloat-abi=hard -mthumb -DECOGEAR_FPV5",
           ("qemu-system-arm", "-M", "mps2-an500", "-cpu", "cortex-m7", "-nographic",
            "-monitor", "none"), "cortex-m7.cmake", system="Generic", processor="arm",
           clang_triple="thumbv7em-none-eabihf", bare_metal=True),
)}

CROSS = tuple(name for name, t in TARGETS.items() if t.cross)


def target(name: str) -> Target:
    try:
        return TARGETS[name]
    except KeyError:
        raise EcogearError(f"--target: unknown target {name!r} "
                           f"(one of {', '.join(TARGETS)})") from None
