"""The exhaustive x86 sweep of ecogear_rt_tanhf, run by test_tanh in a background process
that conftest starts at the beginning of the session (one thread at low priority, on the
core the rest of the suite mostly leaves idle: about 3 minutes of CPU, most of it for the
tiny inputs whose subnormal intermediate products x86 computes slowly).

    python tests/tanh_exhaustive.py OUT.json

Every non-negative float32 below 10.0 (1.09e9 inputs) against torch.tanh; the SSE2 path
bit-identical to the scalar one on every input; exactly odd (each negative gives minus the
positive result); in [0, 1]. OUT.json: the largest |error|, where, and the break counts."""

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
"""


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

    def check(start: int) -> tuple[float, float, list[int]]:
        x = np.arange(start, min(start + chunk, end), dtype=np.uint32).view(np.float32)
        ref = torch.tanh(torch.from_numpy(x)).numpy()
        worst, worst_i = ctypes.c_double(0.0), ctypes.c_long(0)
        counts = (ctypes.c_long * 3)()
        lib.tanh_check(x.ctypes.data_as(ctypes.c_void_p), ref.ctypes.data_as(ctypes.c_void_p),
                       ctypes.c_long(len(x)), ctypes.byref(worst), ctypes.byref(worst_i),
                       counts)
        return worst.value, float(x[worst_i.value]), list(counts)

    torch.set_num_threads(1)  # one core: the suite's other work keeps the rest
    results = [check(start) for start in range(0, end, chunk)]
    worst, worst_x, _ = max(results)
    bad = np.sum([r[2] for r in results], axis=0).tolist()
    return {"inputs": end, "max_abs_error": worst, "at": worst_x,
            "vector_differs": bad[0], "not_odd": bad[1], "out_of_range": bad[2]}


if __name__ == "__main__":
    Path(sys.argv[1]).write_text(json.dumps(sweep()))
