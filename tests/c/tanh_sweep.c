/* Sweeps float32 bit patterns of [0, 10) with a stride, and their negatives, through
 * ecogear_rt_tanh_inplace (whatever path the build selects: NEON, SSE2 or scalar) and prints
 * the largest |y - tanh(x)| against double-precision libm tanh, plus counts of outputs
 * outside [-1, 1] and of odd-symmetry breaks. Where the tanh is also fused into the dense
 * blocks (AArch64, GCC), every input goes through that path too, by identity weights (a
 * 32-wide and a 16-wide block), and the count of outputs that differ from the pass's is
 * printed. Usage: tanh_sweep STRIDE */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ecogear_kernels.h"

#if ECOGEAR_A64_FUSED_TANH
static float w32[32 * 32], w16[16 * 16], zero[32]; /* blocked: 32 (16) weights per input */
#endif

int main(int argc, char **argv)
{
    const uint32_t stride = argc > 1 ? (uint32_t)strtoul(argv[1], 0, 10) : 17u;
    const float ten = 10.0f;
    float x[16], y[16], z[16];
    uint32_t end, b;
    double worst = 0.0, worst_x = 0.0;
    long n = 0, out_of_range = 0, not_odd = 0;
    int k;
#if ECOGEAR_A64_FUSED_TANH
    long fused_differs = 0;
    float xin[32], f32[32], f16[16];
    for (k = 0; k < 32; ++k) {
        w32[k * 32 + k] = 1.0f; /* y = tanh(0 + 1 x_k + 0 x_j ...): exactly tanh(x_k) */
    }
    for (k = 0; k < 16; ++k) {
        w16[k * 16 + k] = 1.0f;
    }
#endif
    if (stride == 0) {
        return 2;
    }
    memcpy(&end, &ten, sizeof end);
    for (b = 0; b < end; b += 16u * stride) {
        for (k = 0; k < 16; ++k) {
            uint32_t u = b + (uint32_t)k * stride;
            u = u < end ? u : end - 1u;
            memcpy(&x[k], &u, sizeof u);
            y[k] = x[k];
            z[k] = -x[k];
        }
        ecogear_rt_tanh_inplace(y, 16);
        ecogear_rt_tanh_inplace(z, 16);
#if ECOGEAR_A64_FUSED_TANH
        for (k = 0; k < 16; ++k) {
            xin[k] = x[k];
            xin[16 + k] = -x[k];
        }
        ecogear_rt_dense_tanh(w32, zero, xin, f32, 32, 32);
        ecogear_rt_dense_tanh(w16, zero, x, f16, 16, 16);
        for (k = 0; k < 16; ++k) { /* as values: the fused path gives +0 for -0 (0 + -0) */
            fused_differs += (f32[k] != y[k]) + (f32[16 + k] != z[k]) + (f16[k] != y[k]);
        }
#endif
        for (k = 0; k < 16; ++k) {
            const double e = fabs((double)y[k] - tanh((double)x[k]));
            if (e > worst) {
                worst = e;
                worst_x = (double)x[k];
            }
            out_of_range += !(y[k] >= 0.0f && y[k] <= 1.0f);
            not_odd += z[k] != -y[k];
        }
        n += 32;
    }
    printf("inputs %ld max_abs_error %.9g at %.9g out_of_range %ld not_odd %ld", n, worst,
           worst_x, out_of_range, not_odd);
#if ECOGEAR_A64_FUSED_TANH
    printf(" fused_differs %ld", fused_differs);
#endif
    printf("\n");
    return 0;
}
