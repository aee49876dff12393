/*
 * ecogear runtime: the SSE2 kernels of x86-64 host builds (ecogear_kernels.h picks them),
 * multiply then add, as the scalar path, so the host's results match the portable ones'.
 */
#ifndef ECOGEAR_KERNELS_SSE2_H
#define ECOGEAR_KERNELS_SSE2_H

/* The same operations as ecogear_rt_tanhf on four lanes (MINPS/MAXPS match the ternaries,
 * NaN included; no FMA; a true division), so its results are bit-identical to the scalar
 * path, which the test suite checks exhaustively. */
static inline __m128 ecogear_rt_tanh_sse(__m128 x)
{
    const __m128 c = _mm_max_ps(_mm_set1_ps(-ECOGEAR_TANH_CLAMP),
                                _mm_min_ps(_mm_set1_ps(ECOGEAR_TANH_CLAMP), x));
    const __m128 x2 = _mm_mul_ps(c, c);
    __m128 p = _mm_set1_ps(ECOGEAR_TANH_A13), q = _mm_set1_ps(ECOGEAR_TANH_B6);
    p = _mm_add_ps(_mm_mul_ps(p, x2), _mm_set1_ps(ECOGEAR_TANH_A11));
    p = _mm_add_ps(_mm_mul_ps(p, x2), _mm_set1_ps(ECOGEAR_TANH_A9));
    p = _mm_add_ps(_mm_mul_ps(p, x2), _mm_set1_ps(ECOGEAR_TANH_A7));
    p = _mm_add_ps(_mm_mul_ps(p, x2), _mm_set1_ps(ECOGEAR_TANH_A5));
    p = _mm_add_ps(_mm_mul_ps(p, x2), _mm_set1_ps(ECOGEAR_TANH_A3));
    p = _mm_add_ps(_mm_mul_ps(p, x2), _mm_set1_ps(ECOGEAR_TANH_A1));
    p = _mm_mul_ps(p, c);
    q = _mm_add_ps(_mm_mul_ps(q, x2), _mm_set1_ps(ECOGEAR_TANH_B4));
    q = _mm_add_ps(_mm_mul_ps(q, x2), _mm_set1_ps(ECOGEAR_TANH_B2));
    q = _mm_add_ps(_mm_mul_ps(q, x2), _mm_set1_ps(ECOGEAR_TANH_B0));
    return _mm_div_ps(p, q);
}

/* A += W[0..3] * XS for the block's 8 (wide) or 4 quads; mul then add, as the scalar path. */
#define ECOGEAR_SSE_MLA(A, W, XS) (A) = _mm_add_ps((A), _mm_mul_ps(_mm_loadu_ps(W), (XS)))
/* The block's accumulators a0..a7 and weight pointer wp are passed in, not picked up from
 * the caller's scope. */
#define ECOGEAR_SSE_SEGMENT(x, n, wide, wp, a0, a1, a2, a3, a4, a5, a6, a7)                   \
    do {                                                                                      \
        int32_t i_;                                                                           \
        for (i_ = 0; i_ < (n); ++i_) {                                                        \
            const __m128 xs_ = _mm_set1_ps((x)[i_]);                                          \
            ECOGEAR_SSE_MLA(a0, wp, xs_);                                                     \
            ECOGEAR_SSE_MLA(a1, (wp) + 4, xs_);                                               \
            ECOGEAR_SSE_MLA(a2, (wp) + 8, xs_);                                               \
            ECOGEAR_SSE_MLA(a3, (wp) + 12, xs_);                                              \
            if (wide) {                                                                       \
                ECOGEAR_SSE_MLA(a4, (wp) + 16, xs_);                                          \
                ECOGEAR_SSE_MLA(a5, (wp) + 20, xs_);                                          \
                ECOGEAR_SSE_MLA(a6, (wp) + 24, xs_);                                          \
                ECOGEAR_SSE_MLA(a7, (wp) + 28, xs_);                                          \
            }                                                                                 \
            (wp) += (wide) ? 32 : 16;                                                         \
        }                                                                                     \
    } while (0)

/* y = b + W [xa; xb] for one block of 32 (wide) or 16 outputs, accumulators in registers;
 * *w is advanced past the block. */
ECOGEAR_HOT_INLINE void ecogear_rt_block_sse(const float **w, const float *b, const float *xa,
                                             int32_t na, const float *xb, int32_t nb,
                                             float *y, int wide)
{
    const float *wp = *w;
    __m128 a0 = _mm_loadu_ps(b), a1 = _mm_loadu_ps(b + 4), a2 = _mm_loadu_ps(b + 8);
    __m128 a3 = _mm_loadu_ps(b + 12), a4 = a0, a5 = a0, a6 = a0, a7 = a0;
    if (wide != 0) {
        a4 = _mm_loadu_ps(b + 16);
        a5 = _mm_loadu_ps(b + 20);
        a6 = _mm_loadu_ps(b + 24);
        a7 = _mm_loadu_ps(b + 28);
    }
    ECOGEAR_SSE_SEGMENT(xa, na, wide, wp, a0, a1, a2, a3, a4, a5, a6, a7);
    ECOGEAR_SSE_SEGMENT(xb, nb, wide, wp, a0, a1, a2, a3, a4, a5, a6, a7);
    *w = wp;
    _mm_storeu_ps(y, a0);
    _mm_storeu_ps(y + 4, a1);
    _mm_storeu_ps(y + 8, a2);
    _mm_storeu_ps(y + 12, a3);
    if (wide != 0) {
        _mm_storeu_ps(y + 16, a4);
        _mm_storeu_ps(y + 20, a5);
        _mm_storeu_ps(y + 24, a6);
        _mm_storeu_ps(y + 28, a7);
    }
}
#define ecogear_rt_block32(w, b, xa, na, xb, nb, y, t) ecogear_rt_block_sse(w, b, xa, na, xb, nb, y, 1)
#define ecogear_rt_block16(w, b, xa, na, xb, nb, y, t) ecogear_rt_block_sse(w, b, xa, na, xb, nb, y, 0)

/* y = tanh(y) in place, n a multiple of 16. */
ECOGEAR_HOT_INLINE void ecogear_rt_tanh_inplace(float *y, int32_t n)
{
    int32_t i;
    for (i = 0; i < n; i += 4) {
        _mm_storeu_ps(y + i, ecogear_rt_tanh_sse(_mm_loadu_ps(y + i)));
    }
}

/* z[0] = bias[0] + r0 . x and z[1] = bias[1] + r1 . x, sharing the loads of x: four at a
 * time, the rest in scalar. */
static inline void ecogear_rt_dot2(const float *r0, const float *r1, const float *x, int32_t n,
                                   const float bias[2], float z[2])
{
    int32_t i;
    float s0, s1;
    const int32_t n4 = n - n % 4;
    __m128 a0 = _mm_setzero_ps(), a1 = _mm_setzero_ps(), lo, hi;
    for (i = 0; i < n4; i += 4) {
        const __m128 v = _mm_loadu_ps(x + i);
        a0 = _mm_add_ps(a0, _mm_mul_ps(_mm_loadu_ps(r0 + i), v));
        a1 = _mm_add_ps(a1, _mm_mul_ps(_mm_loadu_ps(r1 + i), v));
    }
    /* lo = (a0_0 + a0_2, a0_1 + a0_3, a1_0 + a1_2, a1_1 + a1_3) */
    lo = _mm_add_ps(_mm_movelh_ps(a0, a1), _mm_movehl_ps(a1, a0));
    hi = _mm_add_ps(lo, _mm_shuffle_ps(lo, lo, _MM_SHUFFLE(2, 3, 0, 1)));
    s0 = _mm_cvtss_f32(hi);
    s1 = _mm_cvtss_f32(_mm_shuffle_ps(hi, hi, _MM_SHUFFLE(2, 2, 2, 2)));
    i = n4;
    ecogear_rt_dot2_rest(r0, r1, x, i, n, s0, s1, bias, z);
}

/* bias + row . x, for an odd row out: the lane order of ecogear_rt_dot2's sums. */
static inline float ecogear_rt_dot(const float *row, const float *x, int32_t n, float bias)
{
    int32_t i;
    float s;
    const int32_t n4 = n - n % 4;
    __m128 a = _mm_setzero_ps(), lo;
    for (i = 0; i < n4; i += 4) {
        a = _mm_add_ps(a, _mm_mul_ps(_mm_loadu_ps(row + i), _mm_loadu_ps(x + i)));
    }
    /* lo = (a_0 + a_2, a_1 + a_3, ..), then lane 0 + lane 1 */
    lo = _mm_add_ps(a, _mm_movehl_ps(a, a));
    s = _mm_cvtss_f32(_mm_add_ps(lo, _mm_shuffle_ps(lo, lo, _MM_SHUFFLE(1, 1, 1, 1))));
    i = n4;
    return ecogear_rt_dot_rest(row, x, i, n, s, bias);
}

#endif /* ECOGEAR_KERNELS_SSE2_H */
