"""`ecogear-codegen`: the network of a model folder (codegen.nn) or the exact DP MPC of a
config (codegen.dp) as C sources, self-test, benchmark, ECU task example and a CMake project
(codegen.templates), written into OUT atomically and optionally built for the host or a
cross target (codegen.targets, codegen.output), with the output formats asked for over that
build (an FMU: codegen.fmu).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from pathlib import Path

from ..config import Config
from ..errors import EcogearError
from .output import previous_stamp, reuse, same_request, write
from .targets import TARGETS

FORMATS = ("fmu",)  # written over a host build; `--target fmu` on the command line


def generate(model_dir: Path | None, out: Path, target: str, prefix: str | None, do_build: bool,
             command: str, bench_cycles: Sequence[str] | None = None, controller: str = "nn",
             cfg: Config | None = None, formats: Sequence[str] = (),
             calibration: bool = False) -> dict:
    """Renders the network of model_dir (controller "nn") or the DP MPC of cfg ("dp") into
    OUT, builds it for `target` if asked, and writes each of `formats` over it (`a2l`: the
    ASAM MCD-2 MC description of the target build's ECU task; `autosar`: the AUTOSAR
    component). calibration: the routine reads its margin (the network) or its shift cost
    and dwell (the DP), and the guard's limits, at run time (PREFIX_cal)."""
    if out.exists() and not out.is_dir():
        raise EcogearError(f"--out: {out} exists and is not a folder")
    if "a2l" in formats and not do_build:
        raise EcogearError("--a2l: needs --build (the addresses come from the linked ECU task)")
    if "a2l" in formats and not TARGETS[target].cross:
        raise EcogearError("--a2l: needs a cross target (the host build links the routine as a "
                           "shared library, whose addresses are not fixed)")
    if controller == "dp":
        from . import dp  # numba's import (a second) only where the DP is generated

        assert cfg is not None
        inputs = dp.request_key(cfg, prefix, bench_cycles)
        render = partial(dp.render_dp, cfg)
    else:  # the network of the problem the model folder was trained for
        assert model_dir is not None
        from ..nn.manifest import read_manifest
        from ..problems import of_manifest

        routine = of_manifest(read_manifest(model_dir, only=()))
        inputs = routine.render_key(model_dir, prefix, bench_cycles)
        render = partial(routine.render, model_dir)
    key = inputs | {"target": target, "formats": list(formats), "calibration": calibration}
    previous = previous_stamp(out)
    if same_request(previous, key):  # nothing to render: the same inputs made OUT
        assert previous is not None
        reuse(out, previous, target, do_build, formats)
        return {"unchanged": True, **previous}
    files, derived = render(prefix, command, bench_cycles, formats, calibration)
    stamp = inputs | derived  # the inputs part computed once, above
    stamp["target"] = target
    if formats:
        stamp["formats"] = list(formats)
    write(out, files, stamp, target, do_build, formats)
    return {"unchanged": False, **stamp}
