/*
 * ecogear runtime: the portable scalar kernels (ecogear_kernels.h picks them for a target
 * without NEON, SSE2 or an M-profile FPU, or under -DECOGEAR_PORTABLE): eight accumulators
 * in registers per block, each output's products added in input order.
 */
#ifndef ECOGEAR_KERNELS_PORTABLE_H
#define ECOGEAR_KERNELS_PORTABLE_H

/* w * x + a: fused where the FPU has a fast single-precision FMA (GCC and clang define
 * __FP_FAST_FMAF: the Cortex-M7's VFMA.F32, one instruction, no libm call; under ISO C GCC
 * contracts nothing itself), else a multiply then an add (x86-64 without -mfma, as the SSE2
 * path). */
ECOGEAR_HOT_INLINE float ecogear_rt_madd(float w, float x, float a)
{
#if defined(__FP_FAST_FMAF)
    return fmaf(w, x, a);
#else
    return w * x + a;
#endif
}
/* a0..a7 += the 8 weights at p (stride bw per input) times x[0..n), p advanced: the block's
 * eight accumulators stay in registers (an array of them is kept in memory by GCC, a load
 * and a store per multiply-add). Each output still adds its products in input order. */
#define ECOGEAR_ACCUMULATE8(p, x, n, bw, a0, a1, a2, a3, a4, a5, a6, a7)                      \
    do {                                                                                      \
        int32_t i_;                                                                           \
        for (i_ = 0; i_ < (n); ++i_) {                                                        \
            const float x_ = (x)[i_];                                                         \
            (a0) = ecogear_rt_madd((p)[0], x_, (a0));                                            \
            (a1) = ecogear_rt_madd((p)[1], x_, (a1));                                            \
            (a2) = ecogear_rt_madd((p)[2], x_, (a2));                                            \
            (a3) = ecogear_rt_madd((p)[3], x_, (a3));                                            \
            (a4) = ecogear_rt_madd((p)[4], x_, (a4));                                            \
            (a5) = ecogear_rt_madd((p)[5], x_, (a5));                                            \
            (a6) = ecogear_rt_madd((p)[6], x_, (a6));                                            \
            (a7) = ecogear_rt_madd((p)[7], x_, (a7));                                            \
            (p) = &(p)[(bw)];                                                                 \
        }                                                                                     \
    } while (0)

/* y = b + W [xa; xb] for one block of bw outputs (a multiple of 8), eight at a time; *w is
 * advanced past the block. */
ECOGEAR_HOT_INLINE void ecogear_rt_block(const float **w, const float *b, const float *xa,
                                    int32_t na, const float *xb, int32_t nb, float *y,
                                    int32_t bw)
{
    int32_t r;
    for (r = 0; r < bw; r += 8) {
        const float *p = *w + r;
        float a0 = b[r], a1 = b[r + 1], a2 = b[r + 2], a3 = b[r + 3];
        float a4 = b[r + 4], a5 = b[r + 5], a6 = b[r + 6], a7 = b[r + 7];
        ECOGEAR_ACCUMULATE8(p, xa, na, bw, a0, a1, a2, a3, a4, a5, a6, a7);
        ECOGEAR_ACCUMULATE8(p, xb, nb, bw, a0, a1, a2, a3, a4, a5, a6, a7);
        y[r] = a0;
        y[r + 1] = a1;
        y[r + 2] = a2;
        y[r + 3] = a3;
        y[r + 4] = a4;
        y[r + 5] = a5;
        y[r + 6] = a6;
        y[r + 7] = a7;
    }
    *w += (na + nb) * bw;
}
#define ecogear_rt_block32(w, b, xa, na, xb, nb, y, t) ecogear_rt_block(w, b, xa, na, xb, nb, y, 32)
#define ecogear_rt_block16(w, b, xa, na, xb, nb, y, t) ecogear_rt_block(w, b, xa, na, xb, nb, y, 16)

/* y = tanh(y) in place, n a multiple of 16. */
ECOGEAR_HOT_INLINE void ecogear_rt_tanh_inplace(float *y, int32_t n)
{
    ecogear_rt_tanh_each(y, n);
}

/* z[0] = bias[0] + r0 . x and z[1] = bias[1] + r1 . x. */
static inline void ecogear_rt_dot2(const float *r0, const float *r1, const float *x, int32_t n,
                                   const float bias[2], float z[2])
{
    ecogear_rt_dot2_rest(r0, r1, x, 0, n, 0.0f, 0.0f, bias, z);
}

/* bias + row . x, for an odd row out. */
static inline float ecogear_rt_dot(const float *row, const float *x, int32_t n, float bias)
{
    return ecogear_rt_dot_rest(row, x, 0, n, 0.0f, bias);
}

#endif /* ECOGEAR_KERNELS_PORTABLE_H */
