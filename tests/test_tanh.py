"""Exhaustive check of the runtime tanh against torch.tanh: every non-negative float32 below
10.0 (1.09e9 inputs; tanh and the approximation are both exactly odd, and from 9.0 on both
are 1.0f), plus the special values."""

import ctypes
import subprocess

import numpy as np
import torch

from ecogear.resources import runtime_dir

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


def test_tanh_exhaustive_error_bound(tmp_path):
    lib, fp = _lib(tmp_path)
    end = int(np.array(10.0, np.float32).view(np.uint32))
    chunk = 1 << 24
    worst, worst_x = 0.0, 0.0
    y = np.empty(chunk, np.float32)
    for start in range(0, end, chunk):
        bits = np.arange(start, min(start + chunk, end), dtype=np.uint32)
        x = bits.view(np.float32)
        out = y[: len(x)]
        lib.tanh_array(x.ctypes.data_as(fp), out.ctypes.data_as(fp), len(x))
        ref = torch.tanh(torch.from_numpy(x)).numpy()
        err = np.abs(out.astype(np.float64) - ref.astype(np.float64))
        i = int(np.argmax(err))
        if err[i] > worst:
            worst, worst_x = float(err[i]), float(x[i])
        assert np.all(out <= 1.0) and np.all(out >= 0.0)
    print(f"tanh max abs error {worst:.3g} at x={worst_x!r}")
    assert worst <= MAX_ABS_ERROR


def test_tanh_special_values(tmp_path):
    lib, fp = _lib(tmp_path)
    x = np.array([0.0, -0.0, 1e-30, -1e-30, 1e-45, 20.0, -20.0, 3e38, -3e38, np.inf, -np.inf,
                  np.nan], np.float32)
    y = np.empty_like(x)
    lib.tanh_array(x.ctypes.data_as(fp), y.ctypes.data_as(fp), len(x))
    assert y[:11].tolist() == [0.0, 0.0, 1e-30, -1e-30, float(np.float32(1e-45)), 1.0, -1.0,
                               1.0, -1.0, 1.0, -1.0] or np.allclose(y[:11], [0, 0, 1e-30, -1e-30,
                                                                              1e-45, 1, -1, 1, -1,
                                                                              1, -1], atol=1e-7)
    assert np.isnan(y[11])
    # exactly odd
    xs = np.linspace(-9, 9, 10001, dtype=np.float32)
    ys = np.empty_like(xs)
    lib.tanh_array(xs.ctypes.data_as(fp), ys.ctypes.data_as(fp), len(xs))
    assert np.array_equal(ys, -ys[::-1])
