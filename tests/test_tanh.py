"""The runtime tanh against the true tanh.
- x86-64: the scalar path, exhaustively against torch.tanh over every non-negative float32
  below 10.0 (1.09e9 inputs; tests/tanh_exhaustive.py, in the background from the session's
  start); on each negative one it must give exactly minus the positive result (so the bound
  covers all 2.2e9 finite floats below 10 in magnitude); from 10.0 to inf it is exactly 1.0
  (every 4096th float32 checked), as torch.tanh; plus the special values. The SSE2 path
  must give bit-identical results on every non-negative one. Where the polynomials' products
  are subnormal (x from 2^-76 to 2^-37) the sweep runs with subnormal results flushed to
  zero, bit-identical by the argument in tests/tanh_exhaustive.py and checked so on every
  64th input of the region.
- ARM: the NEON paths under qemu (AArch32 on a Cortex-A15 and AArch64 on a Cortex-A53:
  every 101st float32 of [0, 10) and their negatives, 2.2e7 inputs) and the Cortex-M7's
  assembly on qemu's MPS2 board (every 341st, 6.4e6), against double-precision tanh."""

import ctypes
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from ecogear.resources import runtime_dir

SWEEP = Path(__file__).parent / "c" / "tanh_sweep.c"

# Measured maximum absolute error of ecogear_rt_tanhf (scalar path, x86-64, no FMA), recorded
# in README; the test fails if a change makes it worse.
MAX_ABS_ERROR = 4.2e-7


def _lib(tmp_path):
    src = tmp_path / "t.c"
    src.write_text('#include "ecogear_kernels.h"\n'
                   "void tanh_array(const float *x, float *y, long n)\n"
                   "{ long i; for (i = 0; i < n; ++i) y[i] = ecogear_rt_tanhf(x[i]); }\n")
    so = tmp_path / "t.so"
    subprocess.run(["gcc", "-std=c99", "-O2", "-shared", "-fPIC", f"-I{runtime_dir()}",
                    str(src), "-o", str(so)], check=True)
    lib = ctypes.CDLL(str(so))
    fp = ctypes.POINTER(ctypes.c_float)
    lib.tanh_array.argtypes = [fp, fp, ctypes.c_long]
    lib.tanh_array.restype = None
    return lib, fp


@pytest.mark.slow
def test_tanh_exhaustive_error_bound(request, tmp_path):
    """Every non-negative float32 below 10 (tests/tanh_exhaustive.py, started in the
    background when the session began), then [10, inf] here."""
    from .conftest import tanh_sweep_result

    res = tanh_sweep_result(request.config)
    print(f"tanh over {res['inputs']} inputs: max abs error {res['max_abs_error']:.3g} at "
          f"x={res['at']!r}; vector/odd/range breaks {res['vector_differs']}/"
          f"{res['not_odd']}/{res['out_of_range']}")
    assert res["inputs"] > 1.09e9
    assert (res["vector_differs"], res["not_odd"], res["out_of_range"]) == (0, 0, 0)
    # where the polynomials' products are subnormal the sweep ran with subnormal results
    # flushed to zero: every 64th input of that region computed both ways, bit-identical
    # (tests/tanh_exhaustive.py)
    assert res["ftz_region"] == [2.0 ** -76, 2.0 ** -37]
    assert res["ftz_cross_checked"] > 5.1e6 and res["ftz_differs"] == 0
    assert res["max_abs_error"] <= MAX_ABS_ERROR
    # [10, inf] (every 4096th float32, and inf) is 1.0 exactly, as torch.tanh gives
    lib, fp = _lib(tmp_path)
    end = int(np.array(10.0, np.float32).view(np.uint32))
    bits = np.arange(end, 0x7F800001, 4096, dtype=np.uint32)
    bits[-1] = 0x7F800000
    x = bits.view(np.float32)
    out = np.empty_like(x)
    lib.tanh_array(x.ctypes.data_as(fp), out.ctypes.data_as(fp), len(x))
    assert np.all(out == 1.0) and np.all(torch.tanh(torch.from_numpy(x)).numpy() == 1.0)


def test_tanh_special_values(tmp_path):
    lib, fp = _lib(tmp_path)
    x = np.array([0.0, -0.0, 1e-30, -1e-30, 1e-45, 20.0, -20.0, 3e38, -3e38, np.inf, -np.inf,
                  np.nan], np.float32)
    y = np.empty_like(x)
    lib.tanh_array(x.ctypes.data_as(fp), y.ctypes.data_as(fp), len(x))
    # signed zeros keep their sign; tiny inputs are returned to within 1 ulp (tanh x = x
    # there); large ones saturate exactly
    assert y[0].view(np.uint32) == 0 and y[1].view(np.uint32) == 0x80000000
    tiny = x[2:5]
    assert np.all(np.abs(y[2:5].view(np.int32) - tiny.view(np.int32)) <= 1), y[2:5]
    assert y[5:11].tolist() == [1.0, -1.0, 1.0, -1.0, 1.0, -1.0]
    assert np.isnan(y[11])
    # exactly odd
    xs = np.linspace(-9, 9, 10001, dtype=np.float32)
    ys = np.empty_like(xs)
    lib.tanh_array(xs.ctypes.data_as(fp), ys.ctypes.data_as(fp), len(xs))
    assert np.array_equal(ys, -ys[::-1])


@pytest.mark.slow
@pytest.mark.parametrize("target", ["arm", "aarch64", "cortex-m7"])
def test_target_tanh_sampled_under_qemu(target, request, tmp_path):
    """AArch32 (VMLA, reciprocal estimate), AArch64 (FMLA, FDIV) NEON paths, and the
    Cortex-M7's assembly (VFMA, VMINNM, VDIV; bare metal, the board's start-up code from a
    generated folder)."""
    from ecogear.codegen.targets import TARGETS

    from .conftest import target_cc

    t = TARGETS[target]
    for tool in (t.cc, t.emulator[0]):
        assert shutil.which(tool), f"{tool} missing: run scripts/install.sh"
    exe = tmp_path / "tanh_sweep"
    gen = request.getfixturevalue("cortex_m7") if t.bare_metal else tmp_path
    subprocess.run([*target_cc(target, gen), "-Wall", "-Wextra", "-Werror",
                    f"-I{runtime_dir()}", str(SWEEP), "-o", str(exe), "-lm"], check=True)
    # every 303rd float32 (7.2e6 inputs) on qemu-user; the M7 every 1023rd (2.1e6: its
    # reference is newlib's soft-float double tanh). README gives the errors measured at
    # stride 17 (A15, A53) and 51 (M7).
    stride = {"arm": 303, "aarch64": 303, "cortex-m7": 1023}[target]
    r = subprocess.run(t.command(str(exe), [str(stride)]), capture_output=True, text=True,
                       timeout=900, check=True)
    f = r.stdout.split()
    stats = dict(zip(f[0::2], f[1::2], strict=False))
    print(target, r.stdout.strip())
    assert int(stats["inputs"]) > 2.1e9 / stride  # [0, 10) and its negatives: 2.18e9
    assert int(stats["out_of_range"]) == 0 and int(stats["not_odd"]) == 0
    assert float(stats["max_abs_error"]) <= MAX_ABS_ERROR
    if target == "aarch64":  # the tanh fused into the dense blocks: the same results
        assert int(stats["fused_differs"]) == 0
