"""The Jinja2 templates and the file table: which template becomes which generated file,
for every controller and per controller, plus the cross targets' toolchain and board files
and a copy of the C runtime."""

from __future__ import annotations

import functools
from collections.abc import Sequence

import jinja2

from ..resources import runtime_dir, templates_dir
from .targets import CROSS, TARGETS


@functools.cache
def _env() -> jinja2.Environment:
    # one per process (its compiled templates reused); compiling them again in every process
    # costs half a second, so the compiled code is kept in Jinja's bytecode cache (a folder
    # of this user's under the temporary directory; an entry whose template changed is
    # compiled again)
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates_dir())),
                              undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True, keep_trailing_newline=True,
                              bytecode_cache=jinja2.FileSystemBytecodeCache())


# template -> generated file, for every controller, then per controller
FILES = {
    "bench.c.j2": "{p}_bench.c", "CMakeLists.txt.j2": "CMakeLists.txt",
    "count_instructions.cmake.j2": "cmake/count_instructions.cmake",
}
# the gear-only routines' contract: one header, one ECU task example for both
_GEAR_ONLY = {"controller.h.j2": "{p}_controller.h", "ecu_task.c.j2": "{p}_ecu_task.c"}


# qemu's MPS2-AN500 board (the bare-metal target's test programs)
BOARD_FILES = {"qemu_board.sh.j2": "cmake/qemu-mps2-an500.sh",
               "mps2_startup.c.j2": "cmake/mps2-an500-startup.c",
               "mps2.ld.j2": "cmake/mps2-an500.ld"}


CONTROLLER_FILES = {
    "nn": {**_GEAR_ONLY, "controller.c.j2": "{p}_controller.c", "weights.h.j2": "{p}_weights.h",
           "weights.c.j2": "{p}_weights.c", "selftest.c.j2": "{p}_selftest.c"},
    "dp": {**_GEAR_ONLY, "dp_controller.c.j2": "{p}_controller.c",
           "dp_selftest.c.j2": "{p}_selftest.c"},
    "ecodrive": {"ecodrive_controller.h.j2": "{p}_controller.h",
                 "ecodrive_controller.c.j2": "{p}_controller.c", "weights.h.j2": "{p}_weights.h",
                 "weights.c.j2": "{p}_weights.c", "ecodrive_selftest.c.j2": "{p}_selftest.c",
                 "ecodrive_ecu_task.c.j2": "{p}_ecu_task.c"},
}


def render_files(ctx: dict, formats: Sequence[str] = ()) -> dict[str, str]:
    """Every generated file from one template context: the controller's own, the shared
    ones, one CMake toolchain file per cross target (so one generated folder builds for any
    of them), the C runtime, and each output format's own files (the FMU's wrapper and
    modelDescription.xml, the AUTOSAR component's ARXML, runnable and test RTE)."""
    env = _env()
    p = ctx["prefix"]
    # an A2L's addresses and types are read from the ECU task's DWARF (-g changes no code)
    from .calibration import cal_context

    ctx = {**ctx, "debug_info": "a2l" in formats, "autosar": "autosar" in formats}
    ctx.setdefault("bench_calls", "bench_nn_windows.c.j2")
    ctx.setdefault("bench_step", "bench_nn_step.c.j2")
    ctx.setdefault("bench_count", "bench_nn_count.c.j2")
    ctx.setdefault("bench_replay", "bench_nn_replay.c.j2")
    ctx.setdefault("bench_desc", "taken from the bundled cycles\n * (the same windows "
                   "ecogear-bench feeds the other methods), window w with current gear "
                   f"w % {ctx['G']}")
    ctx.update(cal_context(ctx))
    files = {**FILES, **CONTROLLER_FILES[ctx["controller"]]}
    if "fmu" in formats:
        from .fmu import fmu_context, fmu_files

        ctx = {**ctx, **fmu_context(ctx)}
        files.update(fmu_files(ctx["controller"]))
    if "autosar" in formats:
        from .autosar import autosar_context, autosar_files

        ctx = {**ctx, **autosar_context(ctx)}
        files.update(autosar_files(ctx["controller"]))
    out = {dst.format(p=p): env.get_template(src).render(**ctx) for src, dst in files.items()}
    for name in CROSS:
        t = TARGETS[name]
        out[f"cmake/{t.toolchain}"] = env.get_template("toolchain.cmake.j2").render(**ctx, t=t)
        if t.bare_metal:  # the board the test programs run on
            for src, dst in BOARD_FILES.items():
                out[dst] = env.get_template(src).render(**ctx, t=t)
    for f in runtime_dir().glob("*.h"):
        out[f"runtime/{f.name}"] = f.read_text(encoding="utf-8")
    return out


