"""The exhaustive x86 sweep of ecogear_rt_tanhf, run by test_tanh in a background process
that conftest starts at the beginning of the session (one thread at low priority).

    python tests/tanh_exhaustive.py OUT.json

Every non-negative float32 below 10.0 (1.09e9 inputs) against torch.tanh; the SSE2 path
bit-identical to the scalar one on every input; exactly odd (each negative gives minus the
positive result); in [0, 1]. OUT.json: the largest |error|, where, the break counts, and the
flush-to-zero region's cross-check.

Below x = 2^-37 the polynomials' products of x*x with a coefficient or partial sum are
subnormal (the smallest coefficient is 2.8e-16), and x86 takes a microcode assist for each:
1 us an input instead of 40 ns, most of this sweep's CPU time before; below 2^-76 x*x
underflows to 0 and the assists stop. In between (39 binades, 327M inputs) each subnormal
product s is added to a coefficient a (|a| >= 2.7e-16, half an ulp of it >= 2^-76, and
|s| < 2^-126), so a + s rounds to a: the result is the same bit for bit with subnormal
results flushed to zero (MXCSR.FTZ: no input is subnormal, the last product p*x >= 2^-84 and
the quotient are normal, and x86-64's -O2 without -mfma fuses no multiply-add). So that
region is swept with FTZ on, and every 64th input of it is also computed without, scalar and
vector paths, and must be bit-identical."""

import ctypes
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from ecogear.resources import runtime_dir

# One pass over the float32 values x[0..n) in C: the scalar path, the vector path (SSE2 on
# x86-64) on the same inputs in blocks of 16, the scalar path on the negatives, and
# |y - ref| in double.
CHECK_C = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <xmmintrin.h>
#include "ecogear_kernels.h"
/* counts: [0] vector != scalar, [1] not exactly odd, [2] outside [0, 1] */
void tanh_check(const float *x, const float *ref, long n, double *worst, long *worst_i,
                long counts[3])
{
    long i, k;
    float blk[16], ys[16];
    for (i = 0; i < n; i += 16) {
        const long m = n - i < 16 ? n - i : 16;
        for (k = 0; k < 16; ++k) {
            const float xi = x[i + (k < m ? k : 0)];
            float yn, ymx;
            blk[k] = xi;
            ys[k] = ecogear_rt_tanhf(xi);
            yn = ecogear_rt_tanhf(-xi);
            ymx = -ys[k];
            if (k < m) {
                const double e = fabs((double)ys[k] - (double)ref[i + k]);
                counts[1] += memcmp(&yn, &ymx, sizeof yn) != 0;
                counts[2] += !(ys[k] >= 0.0f && ys[k] <= 1.0f);
                if (e > *worst) {
                    *worst = e;
                    *worst_i = i + k;
                }
            }
        }
        ecogear_rt_tanh_inplace(blk, 16);
        counts[0] += memcmp(blk, ys, (size_t)m * sizeof blk[0]) != 0;
    }
}

/* tanh_check with subnormal results flushed to zero (MXCSR.FTZ), then the mode restored */
void tanh_check_ftz(const float *x, const float *ref, long n, double *worst, long *worst_i,
                    long counts[3])
{
    const unsigned int csr = _mm_getcsr();
    _mm_setcsr(csr | 0x8000u);
    tanh_check(x, ref, n, worst, worst_i, counts);
    _mm_setcsr(csr);
}

/* scalar[i] and vec[i] (n a multiple of 16): both paths' tanh of x[i], with or without FTZ */
void tanh_values(const float *x, long n, int ftz, float *scalar, float *vec)
{
    const unsigned int csr = _mm_getcsr();
    long i;
    if (ftz) {
        _mm_setcsr(csr | 0x8000u);
    }
    for (i = 0; i < n; ++i) {
        scalar[i] = ecogear_rt_tanhf(x[i]);
        vec[i] = x[i];
    }
    for (i = 0; i < n; i += 16) {
        ecogear_rt_tanh_inplace(vec + i, 16);
    }
    _mm_setcsr(csr);
}
"""

# the products subnormal: swept with FTZ (see above), cross-checked on every 64th input
FTZ_FROM = int(np.array(2.0 ** -76, np.float32).view(np.uint32))
FTZ_TO = int(np.array(2.0 ** -37, np.float32).view(np.uint32))
FTZ_SAMPLE = 64


def sweep() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "check.c"
        src.write_text(CHECK_C)
        so = Path(tmp) / "check.so"
        subprocess.run(["gcc", "-std=c99", "-O2", "-shared", "-fPIC", f"-I{runtime_dir()}",
                        str(src), "-o", str(so)], check=True)
        lib = ctypes.CDLL(str(so))
    lib.tanh_check.restype = None
    end = int(np.array(10.0, np.float32).view(np.uint32))
    chunk = 1 << 24

    ptr = ctypes.c_void_p

    def check(lo: int, hi: int, ftz: bool) -> tuple[float, float, list[int]]:
        x = np.arange(lo, hi, dtype=np.uint32).view(np.float32)
        ref = torch.tanh(torch.from_numpy(x)).numpy()
        worst, worst_i = ctypes.c_double(0.0), ctypes.c_long(0)
        counts = (ctypes.c_long * 3)()
        (lib.tanh_check_ftz if ftz else lib.tanh_check)(
            x.ctypes.data_as(ptr), ref.ctypes.data_as(ptr), ctypes.c_long(len(x)),
            ctypes.byref(worst), ctypes.byref(worst_i), counts)
        return worst.value, float(x[worst_i.value]), list(counts)

    def values(x: np.ndarray, ftz: bool) -> tuple[np.ndarray, np.ndarray]:
        scalar, vec = np.empty_like(x), np.empty_like(x)
        lib.tanh_values(x.ctypes.data_as(ptr), ctypes.c_long(len(x)), ctypes.c_int(ftz),
                        scalar.ctypes.data_as(ptr), vec.ctypes.data_as(ptr))
        return scalar.view(np.uint32), vec.view(np.uint32)

    torch.set_num_threads(1)  # one core: the suite's other work keeps the rest
    # the pieces: [0, FTZ_FROM) and [FTZ_TO, end) as IEEE, [FTZ_FROM, FTZ_TO) with FTZ
    edges = sorted({*range(0, end, chunk), FTZ_FROM, FTZ_TO, end})
    results = [check(lo, hi, FTZ_FROM <= lo < FTZ_TO)
               for lo, hi in zip(edges, edges[1:], strict=False)]
    worst, worst_x, _ = max(results)
    bad = np.sum([r[2] for r in results], axis=0).tolist()
    sample = np.arange(FTZ_FROM, FTZ_TO, FTZ_SAMPLE, dtype=np.uint32)
    sample = sample[: len(sample) // 16 * 16].view(np.float32)
    ieee, flushed = values(sample, False), values(sample, True)
    differ = int(np.sum(ieee[0] != flushed[0]) + np.sum(ieee[1] != flushed[1]))
    return {"inputs": end, "max_abs_error": worst, "at": worst_x,
            "vector_differs": bad[0], "not_odd": bad[1], "out_of_range": bad[2],
            "ftz_region": [float(np.uint32(FTZ_FROM).view(np.float32)),
                           float(np.uint32(FTZ_TO).view(np.float32))],
            "ftz_cross_checked": len(sample), "ftz_differs": differ}


if __name__ == "__main__":
    Path(sys.argv[1]).write_text(json.dumps(sweep()))
