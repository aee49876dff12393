/*
 * ecogear runtime: dense-layer kernels and a bounded-error tanh for generated controllers.
 *
 * Hand-written C99. Everything is `static inline`, so each generated controller gets its own
 * copy and two controllers with different prefixes link together without clashes.
 * No heap, no globals, no libm on the hot path.
 *
 * Weight layout ("blocked"): a layer with n_out outputs (padded to a multiple of 4) and n_in
 * inputs is stored as n_out/4 blocks; block j holds W[4j..4j+3][i] for i = 0..n_in-1,
 * interleaved: w[(j*n_in + i)*4 + r] = W[4j+r][i]. The NEON path reads one quad per input;
 * the scalar path reads the same array.
 *
 * Floating point: the NEON path uses fused multiply-add (VFMA). The scalar path is written
 * as a*b+c; GCC contracts it to FMA where the target has one (ARM VFPv4) and not on x86-64
 * without -mfma. Tests bound the difference from PyTorch either way.
 */
#ifndef ECOGEAR_KERNELS_H
#define ECOGEAR_KERNELS_H

#include <stdint.h>

#if defined(__ARM_NEON) || defined(__ARM_NEON__)
#include <arm_neon.h>
#define ECOGEAR_USE_NEON 1
#else
#define ECOGEAR_USE_NEON 0
#endif

/* Rational approximation of tanh (odd 13/6 minimax, the coefficients of Eigen's ptanh_float),
 * input clamped to +-7.90531110763549805 where it reaches 1.0f. The maximum absolute error
 * against torch.tanh over every float32 input is measured exhaustively by the test suite
 * (tests/test_tanh.py) and recorded in README. */
#define ECOGEAR_TANH_CLAMP 7.90531110763549805f
#define ECOGEAR_TANH_A1 4.89352455891786e-03f
#define ECOGEAR_TANH_A3 6.37261928875436e-04f
#define ECOGEAR_TANH_A5 1.48572235717979e-05f
#define ECOGEAR_TANH_A7 5.12229709037114e-08f
#define ECOGEAR_TANH_A9 -8.60467152213735e-11f
#define ECOGEAR_TANH_A11 2.00018790482477e-13f
#define ECOGEAR_TANH_A13 -2.76076847742355e-16f
#define ECOGEAR_TANH_B0 4.89352518554385e-03f
#define ECOGEAR_TANH_B2 2.26843463243900e-03f
#define ECOGEAR_TANH_B4 1.18534705686654e-04f
#define ECOGEAR_TANH_B6 1.19825839466702e-06f

static inline float ecogear_rt_tanhf(float x)
{
    float c, x2, p, q;
    /* NaN propagates: both comparisons are false. */
    c = x > ECOGEAR_TANH_CLAMP ? ECOGEAR_TANH_CLAMP : x;
    c = c < -ECOGEAR_TANH_CLAMP ? -ECOGEAR_TANH_CLAMP : c;
    x2 = c * c;
    p = ECOGEAR_TANH_A13;
    p = p * x2 + ECOGEAR_TANH_A11;
    p = p * x2 + ECOGEAR_TANH_A9;
    p = p * x2 + ECOGEAR_TANH_A7;
    p = p * x2 + ECOGEAR_TANH_A5;
    p = p * x2 + ECOGEAR_TANH_A3;
    p = p * x2 + ECOGEAR_TANH_A1;
    p = p * c;
    q = ECOGEAR_TANH_B6;
    q = q * x2 + ECOGEAR_TANH_B4;
    q = q * x2 + ECOGEAR_TANH_B2;
    q = q * x2 + ECOGEAR_TANH_B0;
    return p / q;
}

#if ECOGEAR_USE_NEON
/* Four lanes of the same approximation; the division is a reciprocal estimate refined by
 * two Newton steps, then one more correction of the quotient. */
static inline float32x4_t ecogear_rt_tanhq(float32x4_t x)
{
    const float32x4_t lim = vdupq_n_f32(ECOGEAR_TANH_CLAMP);
    float32x4_t c = vmaxq_f32(vminq_f32(x, lim), vnegq_f32(lim));
    float32x4_t x2 = vmulq_f32(c, c);
    float32x4_t p = vdupq_n_f32(ECOGEAR_TANH_A13);
    float32x4_t q = vdupq_n_f32(ECOGEAR_TANH_B6);
    float32x4_t r, y;
    p = vfmaq_f32(vdupq_n_f32(ECOGEAR_TANH_A11), p, x2);
    p = vfmaq_f32(vdupq_n_f32(ECOGEAR_TANH_A9), p, x2);
    p = vfmaq_f32(vdupq_n_f32(ECOGEAR_TANH_A7), p, x2);
    p = vfmaq_f32(vdupq_n_f32(ECOGEAR_TANH_A5), p, x2);
    p = vfmaq_f32(vdupq_n_f32(ECOGEAR_TANH_A3), p, x2);
    p = vfmaq_f32(vdupq_n_f32(ECOGEAR_TANH_A1), p, x2);
    p = vmulq_f32(p, c);
    q = vfmaq_f32(vdupq_n_f32(ECOGEAR_TANH_B4), q, x2);
    q = vfmaq_f32(vdupq_n_f32(ECOGEAR_TANH_B2), q, x2);
    q = vfmaq_f32(vdupq_n_f32(ECOGEAR_TANH_B0), q, x2);
    r = vrecpeq_f32(q);
    r = vmulq_f32(r, vrecpsq_f32(q, r));
    r = vmulq_f32(r, vrecpsq_f32(q, r));
    y = vmulq_f32(p, r);
    /* y += r * (p - q*y): brings the quotient to within an ulp or so of p/q. */
    y = vfmaq_f32(y, r, vfmsq_f32(p, q, y));
    return y;
}
#endif

/* y = act(b + W x) for a blocked layer; n_out4 = outputs rounded up to 4.
 * act: 0 none, 1 tanh, 2 relu. */
static inline void ecogear_rt_dense_blocked(const float *w, const float *b, const float *x,
                                            float *y, int32_t n_out4, int32_t n_in, int act)
{
    int32_t j, i;
#if ECOGEAR_USE_NEON
    for (j = 0; j + 16 <= n_out4; j += 16) {
        const float *wj = w + (j * n_in);
        float32x4_t a0 = vld1q_f32(b + j), a1 = vld1q_f32(b + j + 4);
        float32x4_t a2 = vld1q_f32(b + j + 8), a3 = vld1q_f32(b + j + 12);
        for (i = 0; i < n_in; ++i) {
            const float32x4_t xi = vdupq_n_f32(x[i]);
            a0 = vfmaq_f32(a0, vld1q_f32(wj + 4 * i), xi);
            a1 = vfmaq_f32(a1, vld1q_f32(wj + 4 * (n_in + i)), xi);
            a2 = vfmaq_f32(a2, vld1q_f32(wj + 4 * (2 * n_in + i)), xi);
            a3 = vfmaq_f32(a3, vld1q_f32(wj + 4 * (3 * n_in + i)), xi);
        }
        if (act == 1) {
            a0 = ecogear_rt_tanhq(a0); a1 = ecogear_rt_tanhq(a1);
            a2 = ecogear_rt_tanhq(a2); a3 = ecogear_rt_tanhq(a3);
        } else if (act == 2) {
            const float32x4_t z = vdupq_n_f32(0.0f);
            a0 = vmaxq_f32(a0, z); a1 = vmaxq_f32(a1, z);
            a2 = vmaxq_f32(a2, z); a3 = vmaxq_f32(a3, z);
        }
        vst1q_f32(y + j, a0); vst1q_f32(y + j + 4, a1);
        vst1q_f32(y + j + 8, a2); vst1q_f32(y + j + 12, a3);
    }
    for (; j < n_out4; j += 4) {
        const float *wj = w + (j * n_in);
        float32x4_t a = vld1q_f32(b + j);
        for (i = 0; i < n_in; ++i) {
            a = vfmaq_f32(a, vld1q_f32(wj + 4 * i), vdupq_n_f32(x[i]));
        }
        if (act == 1) {
            a = ecogear_rt_tanhq(a);
        } else if (act == 2) {
            a = vmaxq_f32(a, vdupq_n_f32(0.0f));
        }
        vst1q_f32(y + j, a);
    }
#else
    for (j = 0; j < n_out4; j += 4) {
        const float *wj = w + (j * n_in);
        int32_t r;
        for (r = 0; r < 4; ++r) {
            float a = b[j + r];
            for (i = 0; i < n_in; ++i) {
                a = wj[4 * i + r] * x[i] + a;
            }
            if (act == 1) {
                a = ecogear_rt_tanhf(a);
            } else if (act == 2) {
                a = a > 0.0f ? a : 0.0f;
            }
            y[j + r] = a;
        }
    }
#endif
}

/* Dot product of one row-major weight row with x, plus bias (output layer rows). */
static inline float ecogear_rt_dot(const float *row, const float *x, int32_t n, float bias)
{
    int32_t i = 0;
    float s;
#if ECOGEAR_USE_NEON
    const int32_t n4 = n - n % 4;
    float32x4_t a = vdupq_n_f32(0.0f);
    float32x2_t h;
    for (; i < n4; i += 4) {
        a = vfmaq_f32(a, vld1q_f32(row + i), vld1q_f32(x + i));
    }
    h = vadd_f32(vget_low_f32(a), vget_high_f32(a));
    s = vget_lane_f32(vpadd_f32(h, h), 0);
#else
    s = 0.0f;
#endif
    for (; i < n; ++i) {
        s = row[i] * x[i] + s;
    }
    return s + bias;
}

#endif /* ECOGEAR_KERNELS_H */
