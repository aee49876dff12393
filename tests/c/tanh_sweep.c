/* Sweeps float32 bit patterns of [0, 10) with a stride, and their negatives, through
 * ecogear_rt_tanh_inplace (whatever path the build selects: NEON, SSE2 or scalar) and prints
 * the largest |y - tanh(x)| against double-precision libm tanh, plus counts of outputs
 * outside [-1, 1] and of odd-symmetry breaks. Usage: tanh_sweep STRIDE */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ecogear_kernels.h"

int main(int argc, char **argv)
{
    const uint32_t stride = argc > 1 ? (uint32_t)strtoul(argv[1], 0, 10) : 17u;
    const float ten = 10.0f;
    float x[16], y[16], z[16];
    uint32_t end, b;
    double worst = 0.0, worst_x = 0.0;
    long n = 0, out_of_range = 0, not_odd = 0;
    int k;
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
    printf("inputs %ld max_abs_error %.9g at %.9g out_of_range %ld not_odd %ld\n", n, worst,
           worst_x, out_of_range, not_odd);
    return 0;
}
