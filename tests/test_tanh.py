"""The runtime tanh against the true tanh.
- x86-64: the scalar path, exhaustively against torch.tanh over every non-negative float32
  below 10.0 (1.09e9 inputs); on each negative one it must give exactly minus the positive
  result (so the bound covers all 2.2e9 finite floats below 10 in magnitude); from 10.0 to
  inf it is exactly 1.0 (every 4096th float32 checked), as torch.tanh; plus the special
  values. The SSE2 path must give bit-identical results on every non-negative one.
- ARM: the NEON paths under qemu (AArch32 on a Cortex-A15: every 17th float32 of [0, 10)
  and their negatives, 1.3e8 inputs; AArch64 on a Cortex-A53: every 51st, 4.3e7), against
  double-precision tanh."""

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
    src.write_text('#include <string.h>\n#include "ecogear_kernels.h"\n'
                   "void tanh_array(const float *x, float *y, long n)\n"
                   "{ long i; for (i = 0; i < n; ++i) y[i] = ecogear_rt_tanhf(x[i]); }\n"
                   "/* the vector path (SSE2 on x86-64), n a multiple of 16 */\n"
                   "void tanh_inplace(float *y, long n)\n"
                   "{ long i; for (i = 0; i < n; i += 16) ecogear_rt_tanh_inplace(y + i, 16); }\n")
    so = tmp_path / "t.so"
    subprocess.run(["gcc", "-std=c99", "-O2", "-shared", "-fPIC", f"-I{runtime_dir()}",
                    str(src), "-o", str(so)], check=True)
    lib = ctypes.CDLL(str(so))
    fp = ctypes.POINTER(ctypes.c_float)
    lib.tanh_array.argtypes = [fp, fp, ctypes.c_long]
    lib.tanh_array.restype = None
    lib.tanh_inplace.argtypes = [fp, ctypes.c_long]
    lib.tanh_inplace.restype = None
    return lib, fp


@pytest.mark.slow
def test_tanh_exhaustive_error_bound(tmp_path):
    lib, fp = _lib(tmp_path)
    end = int(np.array(10.0, np.float32).view(np.uint32))
    chunk = 1 << 24
    worst, worst_x = 0.0, 0.0
    y = np.empty(chunk, np.float32)
    vec = np.empty(chunk, np.float32)
    for start in range(0, end, chunk):
        bits = np.arange(start, min(start + chunk, end), dtype=np.uint32)
        x = bits.view(np.float32)
        out = y[: len(x)]
        lib.tanh_array(x.ctypes.data_as(fp), out.ctypes.data_as(fp), len(x))
        n16 = -(-len(x) // 16) * 16
        vec[: len(x)] = x
        vec[len(x): n16] = 0.0
        lib.tanh_inplace(vec.ctypes.data_as(fp), n16)
        assert np.array_equal(vec[: len(x)].view(np.uint32), out.view(np.uint32)), start
        # the negatives: exactly odd, bit for bit, so the bound below holds for them too
        neg = np.empty_like(out)
        lib.tanh_array((-x).ctypes.data_as(fp), neg.ctypes.data_as(fp), len(x))
        assert np.array_equal(neg.view(np.uint32), (-out).view(np.uint32)), start
        ref = torch.tanh(torch.from_numpy(x)).numpy()
        err = np.abs(out.astype(np.float64) - ref.astype(np.float64))
        i = int(np.argmax(err))
        if err[i] > worst:
            worst, worst_x = float(err[i]), float(x[i])
        assert np.all(out <= 1.0) and np.all(out >= 0.0)
    print(f"tanh max abs error {worst:.3g} at x={worst_x!r}")
    assert worst <= MAX_ABS_ERROR
    # [10, inf] (every 4096th float32, and inf) is 1.0 exactly, as torch.tanh gives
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
@pytest.mark.parametrize("target", ["arm", "aarch64"])
def test_neon_tanh_sampled_under_qemu(target, tmp_path):
    """AArch32 (VMLA, reciprocal estimate) and AArch64 (FMLA, FDIV) NEON paths."""
    from ecogear.codegen.targets import TARGETS

    t = TARGETS[target]
    for tool in (t.cc, t.emulator[0]):
        assert shutil.which(tool), f"{tool} missing: run scripts/install.sh"
    exe = tmp_path / "tanh_sweep"
    subprocess.run([t.cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", *t.flags.split(),
                    "-static", f"-I{runtime_dir()}", str(SWEEP), "-o", str(exe), "-lm"],
                   check=True)
    # AArch32: every 17th float32 (1.3e8 inputs, as README records); AArch64 every 51st
    # (4.3e7: its error, 2.61e-7 measured at stride 17, is one of FMLA and a true division)
    stride = {"arm": 17, "aarch64": 51}[target]
    r = subprocess.run([*t.emulator, str(exe), str(stride)], capture_output=True, text=True,
                       timeout=900, check=True)
    f = r.stdout.split()
    stats = dict(zip(f[0::2], f[1::2], strict=False))
    print(target, r.stdout.strip())
    assert int(stats["inputs"]) > 2.1e9 / stride  # [0, 10) and its negatives: 2.18e9
    assert int(stats["out_of_range"]) == 0 and int(stats["not_odd"]) == 0
    assert float(stats["max_abs_error"]) <= MAX_ABS_ERROR
