/*
 * ecogear runtime: dense-layer kernels, a bounded-error tanh and the input guard for
 * generated controllers.
 *
 * Hand-written C99. Everything is `static inline`, so each generated controller gets its own
 * copy and two controllers with different prefixes link together without clashes.
 * No heap, no globals, no libm on the hot path.
 *
 * Weight layout ("blocked"): a layer's outputs are padded with zero rows to a multiple of 16
 * and cut into blocks of 32 outputs, the last one 16 wide if the padded count is an odd
 * multiple of 16. A block of width bw starting at output o is stored at w + o*n_in,
 * input-major: w[o*n_in + i*bw + r] = W[o+r][i]. Both paths read one contiguous run of bw
 * weights per input, so a block's accumulators stay in registers (NEON: 8 quads) and x86
 * compilers vectorise the scalar path.
 *
 * Floating point: on AArch32 the NEON dense path multiply-accumulates by scalar (VMLA, not
 * fused: ARMv7 has no by-lane VFMA); the NEON tanh and dot product use VFMA; NEON on ARMv7
 * flushes denormals to zero. AArch64 has no non-fused vector multiply-accumulate, so there
 * every NEON multiply-add is fused (FMLA, by element in the dense layers), denormals are kept
 * (FPCR.FZ is off under Linux) and the tanh divides (FDIV) instead of refining a reciprocal
 * estimate. The scalar path is written as a*b+c. Under ISO C (-std=c99, as the
 * generated CMake project builds: C_EXTENSIONS OFF) GCC does not contract it: ARM VFPv4 gets
 * the non-fused VMLA.F32, which rounds like a multiply then an add. In GNU modes
 * (-std=gnu99, GCC's default) it contracts to VFMA on VFPv4; never on x86-64 without -mfma.
 * Tests bound the difference from PyTorch on each path.
 */
#ifndef ECOGEAR_KERNELS_H
#define ECOGEAR_KERNELS_H

#include <stdbool.h>
#include <stdint.h>
#if defined(__FP_FAST_FMAF)
#include <math.h> /* fmaf: one instruction (the portable kernels' multiply-add, below) */
#endif

/* Three paths: NEON intrinsics (ARM), SSE2 intrinsics (x86-64 host builds: GCC keeps a
 * vectorised accumulator array in memory, about 17,000 instructions per call), and portable
 * scalar C for any other target. -DECOGEAR_PORTABLE forces the scalar path (tested). */
#if (defined(__ARM_NEON) || defined(__ARM_NEON__)) && !defined(ECOGEAR_PORTABLE)
#include <arm_neon.h>
#define ECOGEAR_USE_NEON 1
#else
#define ECOGEAR_USE_NEON 0
#endif
#if ECOGEAR_USE_NEON && defined(__aarch64__)
#define ECOGEAR_A64 1
/* v + a * b (by lane): FMLA, the only vector multiply-add A64 has */
#define ECOGEAR_VMLAQ(v, a, b) vfmaq_f32((v), (a), (b))
#define ECOGEAR_VMLAQ_LANE(v, a, b, l) vfmaq_lane_f32((v), (a), (b), (l))
#else
#define ECOGEAR_A64 0
#endif
/* AArch64 with GCC: the tanh fused into the dense blocks (ecogear_rt_block_neon); clang 14
 * takes no register tuple (float32x4x4_t) as an asm operand, and keeps the tanh pass. */
#if ECOGEAR_A64 && defined(__GNUC__) && !defined(__clang__)
#define ECOGEAR_A64_FUSED_TANH 1
#else
#define ECOGEAR_A64_FUSED_TANH 0
#endif
#if ECOGEAR_USE_NEON && !ECOGEAR_A64
/* v + a * b (by lane): VMLA, a multiply then an add (ARMv7 has no by-lane VFMA) */
#define ECOGEAR_VMLAQ(v, a, b) vmlaq_f32((v), (a), (b))
#define ECOGEAR_VMLAQ_LANE(v, a, b, l) vmlaq_lane_f32((v), (a), (b), (l))
#endif
/* v + a * b and v - a * b, fused where the FPU has VFMA (VFPv4: Cortex-A7/A15/A17; A64); on
 * NEON without VFPv4 (Cortex-A8/A9, -mfpu=neon) vfmaq_f32 does not exist, and a multiply then
 * an add (VMLA, VMLS) takes its place: one more rounding, within the self-test's bounds. */
#if ECOGEAR_USE_NEON && (ECOGEAR_A64 || defined(__ARM_FEATURE_FMA))
#define ECOGEAR_FMAQ(v, a, b) vfmaq_f32((v), (a), (b))
#define ECOGEAR_FMSQ(v, a, b) vfmsq_f32((v), (a), (b))
#elif ECOGEAR_USE_NEON
#define ECOGEAR_FMAQ(v, a, b) vmlaq_f32((v), (a), (b))
#define ECOGEAR_FMSQ(v, a, b) vmlsq_f32((v), (a), (b))
#endif
#if defined(__SSE2__) && !ECOGEAR_USE_NEON && !defined(ECOGEAR_PORTABLE)
#include <emmintrin.h>
#define ECOGEAR_USE_SSE2 1
#else
#define ECOGEAR_USE_SSE2 0
#endif
/* M-profile ARM with a single-precision FPU of 32 registers and VFMA (Cortex-M4F, M7, M33,
 * ...), GCC or clang: the dense layers and the output rows in inline assembly (weights loaded
 * by VLDM in blocks of 8, the accumulators held in registers). The tanh is in assembly too
 * where the FPU is FPv5 (VMINNM/VMAXNM: Cortex-M7, ARMv8-M). clang says so (__ARM_FPV5__);
 * GCC does not tell FPv5 from FPv4, and GNU as accepts VMINNM for an FPv4 core (which would
 * fault on it), so GCC builds for a Cortex-M7 say -DECOGEAR_FPV5 (the cortex-m7 target's
 * flags do); without it they get the C tanh. */
#if !ECOGEAR_USE_NEON && !ECOGEAR_USE_SSE2 && !defined(ECOGEAR_PORTABLE) && defined(__GNUC__) && \
    defined(__ARM_ARCH_PROFILE) && (__ARM_ARCH_PROFILE == 'M') && defined(__ARM_FP) &&      \
    ((__ARM_FP & 4) != 0) && defined(__ARM_FEATURE_FMA) && defined(__thumb2__)
#define ECOGEAR_USE_MVFP 1
#if defined(__ARM_FPV5__) || defined(ECOGEAR_FPV5) || (__ARM_ARCH >= 8)
#define ECOGEAR_MVFP_TANH 1
#else
#define ECOGEAR_MVFP_TANH 0
#endif
#else
#define ECOGEAR_USE_MVFP 0
#define ECOGEAR_MVFP_TANH 0
#endif

/* The dense layers are forced inline, so their sizes are constants: the call, the
 * callee-saved NEON registers and the argument shuffling cost about 40 instructions per
 * block otherwise. */
#if defined(__GNUC__)
#define ECOGEAR_HOT_INLINE static inline __attribute__((always_inline))
#define ECOGEAR_NOINLINE static __attribute__((noinline))
/* A scheduling barrier (an empty asm with a memory clobber), tuned for GCC 12's register
 * allocation of the AArch32 NEON tanh: it changes no result, only the order of the code.
 * Other compilers get nothing; the AArch64 tanh (32 registers) needs none. */
#define ECOGEAR_SCHED_BARRIER() __asm__ volatile("" ::: "memory")
#else
#define ECOGEAR_HOT_INLINE static inline
#define ECOGEAR_NOINLINE static
#define ECOGEAR_SCHED_BARRIER() ((void)0)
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

#if ECOGEAR_USE_SSE2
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
#endif

#if ECOGEAR_USE_NEON
/* The same rational function on four lanes, evaluated in Estrin's scheme with the
 * coefficients held in vector lanes (VMLA by scalar): Horner would cost a register copy per
 * step, since VFMA overwrites its addend. With y = c*c,
 *   p = c * [(A1 + A3 y) + y^2 ((A5 + A7 y) + y^2 (A9 + A11 y + A13 y^2))]
 *   q = (B0 + B2 y) + y^2 (B4 + B6 y)
 * On AArch32 the quotient is a reciprocal estimate, one Newton step (16 bits), then one
 * correction of the quotient itself, t += r*(p - q*t), which squares the relative error; on
 * AArch64 it is a true division (FDIV). The error against tanh is measured by the test suite
 * under qemu for both. */
typedef struct {
    float32x4_t lim, nlim, k0, k1, k2;
} ecogear_rt_tanhq_k;

static inline ecogear_rt_tanhq_k ecogear_rt_tanhq_consts(void)
{
    static const float k[12] = {ECOGEAR_TANH_A1, ECOGEAR_TANH_A3, ECOGEAR_TANH_A5,
                                ECOGEAR_TANH_A7, ECOGEAR_TANH_A9, ECOGEAR_TANH_A11,
                                ECOGEAR_TANH_A13, ECOGEAR_TANH_B0, ECOGEAR_TANH_B2,
                                ECOGEAR_TANH_B4, ECOGEAR_TANH_B6, 0.0f};
    const float *kp = k;
    ecogear_rt_tanhq_k r;
    r.k0 = vld1q_f32(kp);
    r.k1 = vld1q_f32(kp + 4);
    r.k2 = vld1q_f32(kp + 8);
    r.lim = vdupq_n_f32(ECOGEAR_TANH_CLAMP);
    r.nlim = vnegq_f32(r.lim);
    return r;
}

static inline float32x4_t ecogear_rt_tanhq_with(float32x4_t x, const ecogear_rt_tanhq_k *k)
{
    const float32x2_t a13 = vget_low_f32(k->k0), a57 = vget_high_f32(k->k0);
    const float32x2_t a911 = vget_low_f32(k->k1), a13b0 = vget_high_f32(k->k1);
    const float32x2_t b24 = vget_low_f32(k->k2), b6 = vget_high_f32(k->k2);
    const float32x4_t c = vmaxq_f32(vminq_f32(x, k->lim), k->nlim);
    const float32x4_t y = vmulq_f32(c, c), y2 = vmulq_f32(y, y);
    float32x4_t e0 = ECOGEAR_VMLAQ_LANE(vdupq_lane_f32(a13, 0), y, a13, 1);
    float32x4_t e1 = ECOGEAR_VMLAQ_LANE(vdupq_lane_f32(a57, 0), y, a57, 1);
    float32x4_t e2 = ECOGEAR_VMLAQ_LANE(vdupq_lane_f32(a911, 0), y, a911, 1);
    float32x4_t f0 = ECOGEAR_VMLAQ_LANE(vdupq_lane_f32(a13b0, 1), y, b24, 0);
    float32x4_t f1 = ECOGEAR_VMLAQ_LANE(vdupq_lane_f32(b24, 1), y, b6, 0);
    float32x4_t p, q;
    e2 = ECOGEAR_VMLAQ_LANE(e2, y2, a13b0, 0);
    e1 = ECOGEAR_VMLAQ(e1, y2, e2);
    p = vmulq_f32(ECOGEAR_VMLAQ(e0, y2, e1), c);
    q = ECOGEAR_VMLAQ(f0, y2, f1);
#if ECOGEAR_A64
    return vdivq_f32(p, q);
#else
    {
        float32x4_t r = vrecpeq_f32(q), t;
        r = vmulq_f32(r, vrecpsq_f32(q, r));
        t = vmulq_f32(p, r);
        return ECOGEAR_FMAQ(t, r, ECOGEAR_FMSQ(p, q, t));
    }
#endif
}

#endif

#if ECOGEAR_USE_NEON
#if ECOGEAR_A64 && defined(__GNUC__) && !defined(__clang__)
/* AArch64, GCC: four quads in one post-indexed LD1. GCC 12 keeps vld1q_f32_x4's address in
 * a register of its own per load (one ADD each, 1 in 5 instructions of a dense layer). */
static inline float32x4x4_t ecogear_rt_ld4q(const float **p)
{
    float32x4x4_t r;
    __asm__("ld1 {%S0.4s - %V0.4s}, [%1], #64" : "=w"(r), "+r"(*p) : "m"(*(const float(*)[16]) * p));
    return r;
}
#elif ECOGEAR_A64
static inline float32x4x4_t ecogear_rt_ld4q(const float **p)
{
    const float32x4x4_t r = vld1q_f32_x4(*p);
    *p += 16;
    return r;
}
#elif defined(__GNUC__) && !defined(__clang__)
/* AArch32, GCC: four quads in one VLDM with post-increment. GCC 12 has no vld1q_f32_x4 on AArch32,
 * and for consecutive vld1q_f32 it puts every address in its own register (VLD1 takes no
 * immediate offset): 35 instead of 23 instructions per 64 multiply-adds. */
static inline float32x4x4_t ecogear_rt_ld4q(const float **p)
{
    float32x4x4_t r;
    __asm__("vldmia %1!, %h0" : "=w"(r), "+r"(*p) : "m"(*(const float(*)[16]) * p));
    return r;
}
#else
static inline float32x4x4_t ecogear_rt_ld4q(const float **p)
{
    float32x4x4_t r;
    r.val[0] = vld1q_f32(*p);
    r.val[1] = vld1q_f32(*p + 4);
    r.val[2] = vld1q_f32(*p + 8);
    r.val[3] = vld1q_f32(*p + 12);
    *p += 16;
    return r;
}
#endif

/* AArch64, GCC: hides a pointer's value, so that the inputs are loaded where they are used.
 * Otherwise GCC hoists layer 1's inputs out of the loop over blocks as 16 lane broadcasts
 * (DUP), which leaves too few registers for the block and costs copies and spills. */
#if ECOGEAR_A64 && defined(__GNUC__)
#define ECOGEAR_OPAQUE(p) __asm__("" : "+r"(p))
#else
#define ECOGEAR_OPAQUE(p) ((void)0)
#endif

/* A += (16 weights at W) * X[L], W advanced. */
#define ECOGEAR_MLA16(A, W, X, L)                                                             \
    do {                                                                                      \
        const float32x4x4_t w_ = ecogear_rt_ld4q(&(W));                                       \
        (A).val[0] = ECOGEAR_VMLAQ_LANE((A).val[0], w_.val[0], X, L);                         \
        (A).val[1] = ECOGEAR_VMLAQ_LANE((A).val[1], w_.val[1], X, L);                         \
        (A).val[2] = ECOGEAR_VMLAQ_LANE((A).val[2], w_.val[2], X, L);                         \
        (A).val[3] = ECOGEAR_VMLAQ_LANE((A).val[3], w_.val[3], X, L);                         \
    } while (0)

/* Four inputs x[0..3] (one quad) into the block's 16 (A) or 32 (A, B) accumulators. */
#if ECOGEAR_A64
/* A += (16 weights at W) * XQ[L]: FMLA by element of a quad, no lane extraction. */
#define ECOGEAR_MLA16Q(A, W, XQ, L)                                                           \
    do {                                                                                      \
        const float32x4x4_t w_ = ecogear_rt_ld4q(&(W));                                       \
        (A).val[0] = vfmaq_laneq_f32((A).val[0], w_.val[0], XQ, L);                           \
        (A).val[1] = vfmaq_laneq_f32((A).val[1], w_.val[1], XQ, L);                           \
        (A).val[2] = vfmaq_laneq_f32((A).val[2], w_.val[2], XQ, L);                           \
        (A).val[3] = vfmaq_laneq_f32((A).val[3], w_.val[3], XQ, L);                           \
    } while (0)
#define ECOGEAR_MLA_X4(A, B, W, XQ, wide)                                                     \
    do {                                                                                      \
        ECOGEAR_MLA16Q(A, W, XQ, 0);                                                          \
        if (wide) ECOGEAR_MLA16Q(B, W, XQ, 0);                                                \
        ECOGEAR_MLA16Q(A, W, XQ, 1);                                                          \
        if (wide) ECOGEAR_MLA16Q(B, W, XQ, 1);                                                \
        ECOGEAR_MLA16Q(A, W, XQ, 2);                                                          \
        if (wide) ECOGEAR_MLA16Q(B, W, XQ, 2);                                                \
        ECOGEAR_MLA16Q(A, W, XQ, 3);                                                          \
        if (wide) ECOGEAR_MLA16Q(B, W, XQ, 3);                                                \
    } while (0)
#else
#define ECOGEAR_MLA_X4(A, B, W, XQ, wide)                                                     \
    do {                                                                                      \
        const float32x2_t xl_ = vget_low_f32(XQ), xh_ = vget_high_f32(XQ);                    \
        ECOGEAR_MLA16(A, W, xl_, 0);                                                          \
        if (wide) ECOGEAR_MLA16(B, W, xl_, 0);                                                \
        ECOGEAR_MLA16(A, W, xl_, 1);                                                          \
        if (wide) ECOGEAR_MLA16(B, W, xl_, 1);                                                \
        ECOGEAR_MLA16(A, W, xh_, 0);                                                          \
        if (wide) ECOGEAR_MLA16(B, W, xh_, 0);                                                \
        ECOGEAR_MLA16(A, W, xh_, 1);                                                          \
        if (wide) ECOGEAR_MLA16(B, W, xh_, 1);                                                \
    } while (0)
#endif

/* A (and B if wide) += the block's weights times x[0..n); W advanced. Eight inputs per
 * iteration, then four, then one. `wide` is a literal, so the branches fold away. */
#define ECOGEAR_ACCUMULATE(A, B, W, x, n, wide)                                               \
    do {                                                                                      \
        int32_t i_ = 0;                                                                       \
        const float *xs_ = (x); /* advanced by the load itself (post-index) */               \
        ECOGEAR_OPAQUE(xs_);                                                                  \
        for (; i_ + 16 <= (n); i_ += 16) {                                                    \
            const float32x4x4_t xq_ = ecogear_rt_ld4q(&xs_);                                  \
            ECOGEAR_MLA_X4(A, B, W, xq_.val[0], wide);                                        \
            ECOGEAR_MLA_X4(A, B, W, xq_.val[1], wide);                                        \
            ECOGEAR_MLA_X4(A, B, W, xq_.val[2], wide);                                        \
            ECOGEAR_MLA_X4(A, B, W, xq_.val[3], wide);                                        \
        }                                                                                     \
        for (; i_ + 8 <= (n); i_ += 8) {                                                      \
            const float *xp_ = (x) + i_;                                                      \
            ECOGEAR_OPAQUE(xp_);                                                              \
            const float32x4_t x0_ = vld1q_f32(xp_), x1_ = vld1q_f32(xp_ + 4);                 \
            ECOGEAR_MLA_X4(A, B, W, x0_, wide);                                               \
            ECOGEAR_MLA_X4(A, B, W, x1_, wide);                                               \
        }                                                                                     \
        if (i_ + 4 <= (n)) {                                                                  \
            const float32x4_t x0_ = vld1q_f32((x) + i_);                                      \
            ECOGEAR_MLA_X4(A, B, W, x0_, wide);                                               \
            i_ += 4;                                                                          \
        }                                                                                     \
        for (; i_ < (n); ++i_) {                                                              \
            const float32x2_t xd_ = vld1_dup_f32((x) + i_);                                   \
            ECOGEAR_MLA16(A, W, xd_, 0);                                                      \
            if (wide) ECOGEAR_MLA16(B, W, xd_, 0);                                            \
        }                                                                                     \
    } while (0)

#if ECOGEAR_A64 && defined(__GNUC__)
/* The AArch64 tanh's table (ecogear_rt_tanhq_with's Estrin scheme): the five addends first,
 * for one LD4R and one LD1R each, the clamps after the fifth (one LD3R loads it and them),
 * then the multipliers (lanes) and the clamps again (for the tanh pass). */
static const float ecogear_rt_tanh_k64[16] = {
    ECOGEAR_TANH_A1, ECOGEAR_TANH_A5, ECOGEAR_TANH_A9, ECOGEAR_TANH_B0, ECOGEAR_TANH_B4,
    ECOGEAR_TANH_CLAMP, -ECOGEAR_TANH_CLAMP, 0.0f, ECOGEAR_TANH_A3, ECOGEAR_TANH_A7,
    ECOGEAR_TANH_A11, ECOGEAR_TANH_A13, ECOGEAR_TANH_B2, ECOGEAR_TANH_B6, ECOGEAR_TANH_CLAMP,
    -ECOGEAR_TANH_CLAMP};

#if ECOGEAR_A64_FUSED_TANH
/* tanh of a dense block's accumulators in place, the tanh pass's instructions
 * (ecogear_rt_tanh_inplace) on registers: neither stored nor reloaded. One asm statement
 * per block, which loads the multipliers (m0, m1: LDP) and, by one LD3R into c3, the clamps
 * with the fifth addend itself, so none is live across the dense layer, and every register
 * is the compiler's choice (a fixed one would cost a copy of each accumulator it held). FMLA
 * overwrites its addend, so the addends are loaded afresh for each quad (LD4R into a tuple,
 * LD1R; the first pair's fifth comes with the LD3R). One macro per pair of
 * accumulators (operands a0-a7): MISRA C 20.7 forbids pasting a macro parameter into the
 * assembly text. */
#define ECOGEAR_A64_TANH_CONSTS                                                               \
    "ldp %q[m0], %q[m1], [%[k], 32]\n\t" /* (no '#': cppcheck reads it as the operator) */ \
    "ld3r {%S[c3].4s - %U[c3].4s}, [%[k4]]\n\t"
#define ECOGEAR_A64_TANH_A01 \
    "fmin %[a0].4s, %[a0].4s, %T[c3].4s\n\t"                                              \
    "fmin %[a1].4s, %[a1].4s, %T[c3].4s\n\t"                                              \
    "fmax %[a0].4s, %[a0].4s, %U[c3].4s\n\t"                                             \
    "fmax %[a1].4s, %[a1].4s, %U[c3].4s\n\t"                                             \
    "ld4r {%S[ta].4s - %V[ta].4s}, [%[k]]\n\t"                                            \
    "ld4r {%S[tb].4s - %V[tb].4s}, [%[k]]\n\t"                                            \
    "ld1r {%[eb].4s}, [%[k4]]\n\t"                                                        \
    "fmul %[y0].4s, %[a0].4s, %[a0].4s\n\t"                                               \
    "fmul %[y1].4s, %[a1].4s, %[a1].4s\n\t"                                               \
    "fmul %[q0].4s, %[y0].4s, %[y0].4s\n\t"                                               \
    "fmul %[q1].4s, %[y1].4s, %[y1].4s\n\t"                                               \
    "fmla %S[ta].4s, %[y0].4s, %[m0].s[0]\n\t"                                            \
    "fmla %S[tb].4s, %[y1].4s, %[m0].s[0]\n\t"                                            \
    "fmla %T[ta].4s, %[y0].4s, %[m0].s[1]\n\t"                                            \
    "fmla %T[tb].4s, %[y1].4s, %[m0].s[1]\n\t"                                            \
    "fmla %U[ta].4s, %[y0].4s, %[m0].s[2]\n\t"                                            \
    "fmla %U[tb].4s, %[y1].4s, %[m0].s[2]\n\t"                                            \
    "fmla %V[ta].4s, %[y0].4s, %[m1].s[0]\n\t"                                            \
    "fmla %V[tb].4s, %[y1].4s, %[m1].s[0]\n\t"                                            \
    "fmla %S[c3].4s, %[y0].4s, %[m1].s[1]\n\t"                                             \
    "fmla %[eb].4s, %[y1].4s, %[m1].s[1]\n\t"                                             \
    "fmla %U[ta].4s, %[q0].4s, %[m0].s[3]\n\t"                                            \
    "fmla %U[tb].4s, %[q1].4s, %[m0].s[3]\n\t"                                            \
    "fmla %V[ta].4s, %[q0].4s, %S[c3].4s\n\t"                                              \
    "fmla %V[tb].4s, %[q1].4s, %[eb].4s\n\t"                                              \
    "fmla %T[ta].4s, %[q0].4s, %U[ta].4s\n\t"                                             \
    "fmla %T[tb].4s, %[q1].4s, %U[tb].4s\n\t"                                             \
    "fmla %S[ta].4s, %[q0].4s, %T[ta].4s\n\t"                                             \
    "fmla %S[tb].4s, %[q1].4s, %T[tb].4s\n\t"                                             \
    "fmul %S[ta].4s, %S[ta].4s, %[a0].4s\n\t"                                             \
    "fmul %S[tb].4s, %S[tb].4s, %[a1].4s\n\t"                                             \
    "fdiv %[a0].4s, %S[ta].4s, %V[ta].4s\n\t"                                             \
    "fdiv %[a1].4s, %S[tb].4s, %V[tb].4s\n\t"
#define ECOGEAR_A64_TANH_A23 \
    "fmin %[a2].4s, %[a2].4s, %T[c3].4s\n\t"                                              \
    "fmin %[a3].4s, %[a3].4s, %T[c3].4s\n\t"                                              \
    "fmax %[a2].4s, %[a2].4s, %U[c3].4s\n\t"                                             \
    "fmax %[a3].4s, %[a3].4s, %U[c3].4s\n\t"                                             \
    "ld4r {%S[ta].4s - %V[ta].4s}, [%[k]]\n\t"                                            \
    "ld4r {%S[tb].4s - %V[tb].4s}, [%[k]]\n\t"                                            \
    "ld1r {%S[c3].4s}, [%[k4]]\n\t"                                                        \
    "ld1r {%[eb].4s}, [%[k4]]\n\t"                                                        \
    "fmul %[y0].4s, %[a2].4s, %[a2].4s\n\t"                                               \
    "fmul %[y1].4s, %[a3].4s, %[a3].4s\n\t"                                               \
    "fmul %[q0].4s, %[y0].4s, %[y0].4s\n\t"                                               \
    "fmul %[q1].4s, %[y1].4s, %[y1].4s\n\t"                                               \
    "fmla %S[ta].4s, %[y0].4s, %[m0].s[0]\n\t"                                            \
    "fmla %S[tb].4s, %[y1].4s, %[m0].s[0]\n\t"                                            \
    "fmla %T[ta].4s, %[y0].4s, %[m0].s[1]\n\t"                                            \
    "fmla %T[tb].4s, %[y1].4s, %[m0].s[1]\n\t"                                            \
    "fmla %U[ta].4s, %[y0].4s, %[m0].s[2]\n\t"                                            \
    "fmla %U[tb].4s, %[y1].4s, %[m0].s[2]\n\t"                                            \
    "fmla %V[ta].4s, %[y0].4s, %[m1].s[0]\n\t"                                            \
    "fmla %V[tb].4s, %[y1].4s, %[m1].s[0]\n\t"                                            \
    "fmla %S[c3].4s, %[y0].4s, %[m1].s[1]\n\t"                                             \
    "fmla %[eb].4s, %[y1].4s, %[m1].s[1]\n\t"                                             \
    "fmla %U[ta].4s, %[q0].4s, %[m0].s[3]\n\t"                                            \
    "fmla %U[tb].4s, %[q1].4s, %[m0].s[3]\n\t"                                            \
    "fmla %V[ta].4s, %[q0].4s, %S[c3].4s\n\t"                                              \
    "fmla %V[tb].4s, %[q1].4s, %[eb].4s\n\t"                                              \
    "fmla %T[ta].4s, %[q0].4s, %U[ta].4s\n\t"                                             \
    "fmla %T[tb].4s, %[q1].4s, %U[tb].4s\n\t"                                             \
    "fmla %S[ta].4s, %[q0].4s, %T[ta].4s\n\t"                                             \
    "fmla %S[tb].4s, %[q1].4s, %T[tb].4s\n\t"                                             \
    "fmul %S[ta].4s, %S[ta].4s, %[a2].4s\n\t"                                             \
    "fmul %S[tb].4s, %S[tb].4s, %[a3].4s\n\t"                                             \
    "fdiv %[a2].4s, %S[ta].4s, %V[ta].4s\n\t"                                             \
    "fdiv %[a3].4s, %S[tb].4s, %V[tb].4s\n\t"
#define ECOGEAR_A64_TANH_A45 \
    "fmin %[a4].4s, %[a4].4s, %T[c3].4s\n\t"                                              \
    "fmin %[a5].4s, %[a5].4s, %T[c3].4s\n\t"                                              \
    "fmax %[a4].4s, %[a4].4s, %U[c3].4s\n\t"                                             \
    "fmax %[a5].4s, %[a5].4s, %U[c3].4s\n\t"                                             \
    "ld4r {%S[ta].4s - %V[ta].4s}, [%[k]]\n\t"                                            \
    "ld4r {%S[tb].4s - %V[tb].4s}, [%[k]]\n\t"                                            \
    "ld1r {%S[c3].4s}, [%[k4]]\n\t"                                                        \
    "ld1r {%[eb].4s}, [%[k4]]\n\t"                                                        \
    "fmul %[y0].4s, %[a4].4s, %[a4].4s\n\t"                                               \
    "fmul %[y1].4s, %[a5].4s, %[a5].4s\n\t"                                               \
    "fmul %[q0].4s, %[y0].4s, %[y0].4s\n\t"                                               \
    "fmul %[q1].4s, %[y1].4s, %[y1].4s\n\t"                                               \
    "fmla %S[ta].4s, %[y0].4s, %[m0].s[0]\n\t"                                            \
    "fmla %S[tb].4s, %[y1].4s, %[m0].s[0]\n\t"                                            \
    "fmla %T[ta].4s, %[y0].4s, %[m0].s[1]\n\t"                                            \
    "fmla %T[tb].4s, %[y1].4s, %[m0].s[1]\n\t"                                            \
    "fmla %U[ta].4s, %[y0].4s, %[m0].s[2]\n\t"                                            \
    "fmla %U[tb].4s, %[y1].4s, %[m0].s[2]\n\t"                                            \
    "fmla %V[ta].4s, %[y0].4s, %[m1].s[0]\n\t"                                            \
    "fmla %V[tb].4s, %[y1].4s, %[m1].s[0]\n\t"                                            \
    "fmla %S[c3].4s, %[y0].4s, %[m1].s[1]\n\t"                                             \
    "fmla %[eb].4s, %[y1].4s, %[m1].s[1]\n\t"                                             \
    "fmla %U[ta].4s, %[q0].4s, %[m0].s[3]\n\t"                                            \
    "fmla %U[tb].4s, %[q1].4s, %[m0].s[3]\n\t"                                            \
    "fmla %V[ta].4s, %[q0].4s, %S[c3].4s\n\t"                                              \
    "fmla %V[tb].4s, %[q1].4s, %[eb].4s\n\t"                                              \
    "fmla %T[ta].4s, %[q0].4s, %U[ta].4s\n\t"                                             \
    "fmla %T[tb].4s, %[q1].4s, %U[tb].4s\n\t"                                             \
    "fmla %S[ta].4s, %[q0].4s, %T[ta].4s\n\t"                                             \
    "fmla %S[tb].4s, %[q1].4s, %T[tb].4s\n\t"                                             \
    "fmul %S[ta].4s, %S[ta].4s, %[a4].4s\n\t"                                             \
    "fmul %S[tb].4s, %S[tb].4s, %[a5].4s\n\t"                                             \
    "fdiv %[a4].4s, %S[ta].4s, %V[ta].4s\n\t"                                             \
    "fdiv %[a5].4s, %S[tb].4s, %V[tb].4s\n\t"
#define ECOGEAR_A64_TANH_A67 \
    "fmin %[a6].4s, %[a6].4s, %T[c3].4s\n\t"                                              \
    "fmin %[a7].4s, %[a7].4s, %T[c3].4s\n\t"                                              \
    "fmax %[a6].4s, %[a6].4s, %U[c3].4s\n\t"                                             \
    "fmax %[a7].4s, %[a7].4s, %U[c3].4s\n\t"                                             \
    "ld4r {%S[ta].4s - %V[ta].4s}, [%[k]]\n\t"                                            \
    "ld4r {%S[tb].4s - %V[tb].4s}, [%[k]]\n\t"                                            \
    "ld1r {%S[c3].4s}, [%[k4]]\n\t"                                                        \
    "ld1r {%[eb].4s}, [%[k4]]\n\t"                                                        \
    "fmul %[y0].4s, %[a6].4s, %[a6].4s\n\t"                                               \
    "fmul %[y1].4s, %[a7].4s, %[a7].4s\n\t"                                               \
    "fmul %[q0].4s, %[y0].4s, %[y0].4s\n\t"                                               \
    "fmul %[q1].4s, %[y1].4s, %[y1].4s\n\t"                                               \
    "fmla %S[ta].4s, %[y0].4s, %[m0].s[0]\n\t"                                            \
    "fmla %S[tb].4s, %[y1].4s, %[m0].s[0]\n\t"                                            \
    "fmla %T[ta].4s, %[y0].4s, %[m0].s[1]\n\t"                                            \
    "fmla %T[tb].4s, %[y1].4s, %[m0].s[1]\n\t"                                            \
    "fmla %U[ta].4s, %[y0].4s, %[m0].s[2]\n\t"                                            \
    "fmla %U[tb].4s, %[y1].4s, %[m0].s[2]\n\t"                                            \
    "fmla %V[ta].4s, %[y0].4s, %[m1].s[0]\n\t"                                            \
    "fmla %V[tb].4s, %[y1].4s, %[m1].s[0]\n\t"                                            \
    "fmla %S[c3].4s, %[y0].4s, %[m1].s[1]\n\t"                                             \
    "fmla %[eb].4s, %[y1].4s, %[m1].s[1]\n\t"                                             \
    "fmla %U[ta].4s, %[q0].4s, %[m0].s[3]\n\t"                                            \
    "fmla %U[tb].4s, %[q1].4s, %[m0].s[3]\n\t"                                            \
    "fmla %V[ta].4s, %[q0].4s, %S[c3].4s\n\t"                                              \
    "fmla %V[tb].4s, %[q1].4s, %[eb].4s\n\t"                                              \
    "fmla %T[ta].4s, %[q0].4s, %U[ta].4s\n\t"                                             \
    "fmla %T[tb].4s, %[q1].4s, %U[tb].4s\n\t"                                             \
    "fmla %S[ta].4s, %[q0].4s, %T[ta].4s\n\t"                                             \
    "fmla %S[tb].4s, %[q1].4s, %T[tb].4s\n\t"                                             \
    "fmul %S[ta].4s, %S[ta].4s, %[a6].4s\n\t"                                             \
    "fmul %S[tb].4s, %S[tb].4s, %[a7].4s\n\t"                                             \
    "fdiv %[a6].4s, %S[ta].4s, %V[ta].4s\n\t"                                             \
    "fdiv %[a7].4s, %S[tb].4s, %V[tb].4s\n\t"
/* the temporaries (outputs the compiler places) and the table (no "m" operand for it: the
 * wide block's statement has 30 operands, GCC's limit; the table is constant from start-up,
 * so no store to it can be pending) */
#define ECOGEAR_A64_TANH_TMP                                                                  \
    [y0] "=&w"(y0), [y1] "=&w"(y1), [q0] "=&w"(q0), [q1] "=&w"(q1), [ta] "=&w"(ta),         \
        [tb] "=&w"(tb), [eb] "=&w"(eb), [m0] "=&w"(m0), [m1] "=&w"(m1), [c3] "=&w"(c3)
#define ECOGEAR_A64_TANH_IN                                                                   \
    [k] "r"(ecogear_rt_tanh_k64), [k4] "r"(ecogear_rt_tanh_k64 + 4)
#endif
#endif

/* y = b + W [xa; xb] for one block of 32 (wide) or 16 outputs, the accumulators in
 * registers; *w is advanced past the block. act_tanh: y = tanh(that), on AArch64 with GCC in
 * the registers before the store (elsewhere the caller's tanh pass follows). */
ECOGEAR_HOT_INLINE void ecogear_rt_block_neon(const float **w, const float *b, const float *xa,
                                              int32_t na, const float *xb, int32_t nb, float *y,
                                              int wide, int act_tanh)
{
    const float *wp = *w;
#if ECOGEAR_A64
    /* quad by quad (LDP): a four-register LD1 puts the accumulators in one register tuple,
     * which GCC then copies out, a MOV each */
    float32x4x4_t lo, hi;
    lo.val[0] = vld1q_f32(b);
    lo.val[1] = vld1q_f32(b + 4);
    lo.val[2] = vld1q_f32(b + 8);
    lo.val[3] = vld1q_f32(b + 12);
    hi = lo;
    if (wide != 0) {
        hi.val[0] = vld1q_f32(b + 16);
        hi.val[1] = vld1q_f32(b + 20);
        hi.val[2] = vld1q_f32(b + 24);
        hi.val[3] = vld1q_f32(b + 28);
    }
#else
    float32x4x4_t lo = ecogear_rt_ld4q(&b);
    float32x4x4_t hi = (wide != 0) ? ecogear_rt_ld4q(&b) : lo;
#endif
    ECOGEAR_ACCUMULATE(lo, hi, wp, xa, na, wide);
    ECOGEAR_ACCUMULATE(lo, hi, wp, xb, nb, wide);
    *w = wp;
#if ECOGEAR_A64_FUSED_TANH
    if (act_tanh != 0) {
        float32x4_t y0, y1, q0, q1, eb, m0, m1;
        float32x4x4_t ta, tb;
        float32x4x3_t c3; /* the fifth addend (overwritten), the clamp and its negative */
        if (wide != 0) {
            __asm__(ECOGEAR_A64_TANH_CONSTS ECOGEAR_A64_TANH_A01 ECOGEAR_A64_TANH_A23
                    ECOGEAR_A64_TANH_A45 ECOGEAR_A64_TANH_A67
                    : [a0] "+w"(lo.val[0]), [a1] "+w"(lo.val[1]), [a2] "+w"(lo.val[2]),
                      [a3] "+w"(lo.val[3]), [a4] "+w"(hi.val[0]), [a5] "+w"(hi.val[1]),
                      [a6] "+w"(hi.val[2]), [a7] "+w"(hi.val[3]), ECOGEAR_A64_TANH_TMP
                    : ECOGEAR_A64_TANH_IN);
        } else {
            __asm__(ECOGEAR_A64_TANH_CONSTS ECOGEAR_A64_TANH_A01 ECOGEAR_A64_TANH_A23
                    : [a0] "+w"(lo.val[0]), [a1] "+w"(lo.val[1]), [a2] "+w"(lo.val[2]),
                      [a3] "+w"(lo.val[3]), ECOGEAR_A64_TANH_TMP
                    : ECOGEAR_A64_TANH_IN);
        }
    }
#else
    (void)act_tanh;
#endif
    vst1q_f32(y, lo.val[0]);
    vst1q_f32(y + 4, lo.val[1]);
    vst1q_f32(y + 8, lo.val[2]);
    vst1q_f32(y + 12, lo.val[3]);
    if (wide != 0) {
        vst1q_f32(y + 16, hi.val[0]);
        vst1q_f32(y + 20, hi.val[1]);
        vst1q_f32(y + 24, hi.val[2]);
        vst1q_f32(y + 28, hi.val[3]);
    }
}
#define ecogear_rt_block32(w, b, xa, na, xb, nb, y, t) ecogear_rt_block_neon(w, b, xa, na, xb, nb, y, 1, t)
#define ecogear_rt_block16(w, b, xa, na, xb, nb, y, t) ecogear_rt_block_neon(w, b, xa, na, xb, nb, y, 0, t)
#elif ECOGEAR_USE_SSE2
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
#elif ECOGEAR_USE_MVFP
/* One input (register sR of s24-s31) times the 16 weights at [w] (two VLDM of 8, w advanced,
 * then past the other half of a 32-wide block: skip bytes) into the accumulators s0-s15,
 * fused (VFMA), each output in input order as the portable path. One macro per register:
 * MISRA C 20.7 forbids pasting a macro parameter into the assembly text. */
#define ECOGEAR_MV_IN_S24                                                                     \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s0, s16, s24\n\tvfma.f32 s1, s17, s24\n\t"                                      \
    "vfma.f32 s2, s18, s24\n\tvfma.f32 s3, s19, s24\n\t"                                      \
    "vfma.f32 s4, s20, s24\n\tvfma.f32 s5, s21, s24\n\t"                                      \
    "vfma.f32 s6, s22, s24\n\tvfma.f32 s7, s23, s24\n\t"                                      \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s8, s16, s24\n\tvfma.f32 s9, s17, s24\n\t"                                      \
    "vfma.f32 s10, s18, s24\n\tvfma.f32 s11, s19, s24\n\t"                                    \
    "vfma.f32 s12, s20, s24\n\tvfma.f32 s13, s21, s24\n\t"                                    \
    "vfma.f32 s14, s22, s24\n\tvfma.f32 s15, s23, s24\n\t"                                    \
    "add %[w], %[w], %[skip]\n\t"
#define ECOGEAR_MV_IN_S25                                                                     \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s0, s16, s25\n\tvfma.f32 s1, s17, s25\n\t"                                      \
    "vfma.f32 s2, s18, s25\n\tvfma.f32 s3, s19, s25\n\t"                                      \
    "vfma.f32 s4, s20, s25\n\tvfma.f32 s5, s21, s25\n\t"                                      \
    "vfma.f32 s6, s22, s25\n\tvfma.f32 s7, s23, s25\n\t"                                      \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s8, s16, s25\n\tvfma.f32 s9, s17, s25\n\t"                                      \
    "vfma.f32 s10, s18, s25\n\tvfma.f32 s11, s19, s25\n\t"                                    \
    "vfma.f32 s12, s20, s25\n\tvfma.f32 s13, s21, s25\n\t"                                    \
    "vfma.f32 s14, s22, s25\n\tvfma.f32 s15, s23, s25\n\t"                                    \
    "add %[w], %[w], %[skip]\n\t"
#define ECOGEAR_MV_IN_S26                                                                     \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s0, s16, s26\n\tvfma.f32 s1, s17, s26\n\t"                                      \
    "vfma.f32 s2, s18, s26\n\tvfma.f32 s3, s19, s26\n\t"                                      \
    "vfma.f32 s4, s20, s26\n\tvfma.f32 s5, s21, s26\n\t"                                      \
    "vfma.f32 s6, s22, s26\n\tvfma.f32 s7, s23, s26\n\t"                                      \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s8, s16, s26\n\tvfma.f32 s9, s17, s26\n\t"                                      \
    "vfma.f32 s10, s18, s26\n\tvfma.f32 s11, s19, s26\n\t"                                    \
    "vfma.f32 s12, s20, s26\n\tvfma.f32 s13, s21, s26\n\t"                                    \
    "vfma.f32 s14, s22, s26\n\tvfma.f32 s15, s23, s26\n\t"                                    \
    "add %[w], %[w], %[skip]\n\t"
#define ECOGEAR_MV_IN_S27                                                                     \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s0, s16, s27\n\tvfma.f32 s1, s17, s27\n\t"                                      \
    "vfma.f32 s2, s18, s27\n\tvfma.f32 s3, s19, s27\n\t"                                      \
    "vfma.f32 s4, s20, s27\n\tvfma.f32 s5, s21, s27\n\t"                                      \
    "vfma.f32 s6, s22, s27\n\tvfma.f32 s7, s23, s27\n\t"                                      \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s8, s16, s27\n\tvfma.f32 s9, s17, s27\n\t"                                      \
    "vfma.f32 s10, s18, s27\n\tvfma.f32 s11, s19, s27\n\t"                                    \
    "vfma.f32 s12, s20, s27\n\tvfma.f32 s13, s21, s27\n\t"                                    \
    "vfma.f32 s14, s22, s27\n\tvfma.f32 s15, s23, s27\n\t"                                    \
    "add %[w], %[w], %[skip]\n\t"
#define ECOGEAR_MV_IN_S28                                                                     \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s0, s16, s28\n\tvfma.f32 s1, s17, s28\n\t"                                      \
    "vfma.f32 s2, s18, s28\n\tvfma.f32 s3, s19, s28\n\t"                                      \
    "vfma.f32 s4, s20, s28\n\tvfma.f32 s5, s21, s28\n\t"                                      \
    "vfma.f32 s6, s22, s28\n\tvfma.f32 s7, s23, s28\n\t"                                      \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s8, s16, s28\n\tvfma.f32 s9, s17, s28\n\t"                                      \
    "vfma.f32 s10, s18, s28\n\tvfma.f32 s11, s19, s28\n\t"                                    \
    "vfma.f32 s12, s20, s28\n\tvfma.f32 s13, s21, s28\n\t"                                    \
    "vfma.f32 s14, s22, s28\n\tvfma.f32 s15, s23, s28\n\t"                                    \
    "add %[w], %[w], %[skip]\n\t"
#define ECOGEAR_MV_IN_S29                                                                     \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s0, s16, s29\n\tvfma.f32 s1, s17, s29\n\t"                                      \
    "vfma.f32 s2, s18, s29\n\tvfma.f32 s3, s19, s29\n\t"                                      \
    "vfma.f32 s4, s20, s29\n\tvfma.f32 s5, s21, s29\n\t"                                      \
    "vfma.f32 s6, s22, s29\n\tvfma.f32 s7, s23, s29\n\t"                                      \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s8, s16, s29\n\tvfma.f32 s9, s17, s29\n\t"                                      \
    "vfma.f32 s10, s18, s29\n\tvfma.f32 s11, s19, s29\n\t"                                    \
    "vfma.f32 s12, s20, s29\n\tvfma.f32 s13, s21, s29\n\t"                                    \
    "vfma.f32 s14, s22, s29\n\tvfma.f32 s15, s23, s29\n\t"                                    \
    "add %[w], %[w], %[skip]\n\t"
#define ECOGEAR_MV_IN_S30                                                                     \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s0, s16, s30\n\tvfma.f32 s1, s17, s30\n\t"                                      \
    "vfma.f32 s2, s18, s30\n\tvfma.f32 s3, s19, s30\n\t"                                      \
    "vfma.f32 s4, s20, s30\n\tvfma.f32 s5, s21, s30\n\t"                                      \
    "vfma.f32 s6, s22, s30\n\tvfma.f32 s7, s23, s30\n\t"                                      \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s8, s16, s30\n\tvfma.f32 s9, s17, s30\n\t"                                      \
    "vfma.f32 s10, s18, s30\n\tvfma.f32 s11, s19, s30\n\t"                                    \
    "vfma.f32 s12, s20, s30\n\tvfma.f32 s13, s21, s30\n\t"                                    \
    "vfma.f32 s14, s22, s30\n\tvfma.f32 s15, s23, s30\n\t"                                    \
    "add %[w], %[w], %[skip]\n\t"
#define ECOGEAR_MV_IN_S31                                                                     \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s0, s16, s31\n\tvfma.f32 s1, s17, s31\n\t"                                      \
    "vfma.f32 s2, s18, s31\n\tvfma.f32 s3, s19, s31\n\t"                                      \
    "vfma.f32 s4, s20, s31\n\tvfma.f32 s5, s21, s31\n\t"                                      \
    "vfma.f32 s6, s22, s31\n\tvfma.f32 s7, s23, s31\n\t"                                      \
    "vldmia %[w]!, {s16-s23}\n\t"                                                             \
    "vfma.f32 s8, s16, s31\n\tvfma.f32 s9, s17, s31\n\t"                                      \
    "vfma.f32 s10, s18, s31\n\tvfma.f32 s11, s19, s31\n\t"                                    \
    "vfma.f32 s12, s20, s31\n\tvfma.f32 s13, s21, s31\n\t"                                    \
    "vfma.f32 s14, s22, s31\n\tvfma.f32 s15, s23, s31\n\t"                                    \
    "add %[w], %[w], %[skip]\n\t"

/* Sixteen outputs (half of a 32-wide block if wide, else a 16-wide block) over one input
 * segment. */
ECOGEAR_HOT_INLINE void ecogear_rt_half_mvfp(const float **w, const float *init,
                                             const float *x, int32_t n, float *y, int wide)
{
    const float *wp = *w;
    const float *xp = x;
    int32_t n8 = n / 8, n1 = n % 8;
    int32_t skip = 0; /* bytes of the other half of a 32-wide block, per input */
    if (wide != 0) {
        skip = 64;
    }
    /* y[0..16) = init[0..16) + the weights times x[0..n): eight inputs per VLDM and loop
     * pass, then one at a time; init may be y */
    __asm__ volatile("vldmia %[b], {s0-s15}\n\t"
                     "cmp %[n8], #0\n\t"
                     "beq 2f\n"
                     "1:\n\t"
                     "vldmia %[x]!, {s24-s31}\n\t"
                     ECOGEAR_MV_IN_S24 ECOGEAR_MV_IN_S25 ECOGEAR_MV_IN_S26 ECOGEAR_MV_IN_S27
                     ECOGEAR_MV_IN_S28 ECOGEAR_MV_IN_S29 ECOGEAR_MV_IN_S30 ECOGEAR_MV_IN_S31
                     "subs %[n8], %[n8], #1\n\t"
                     "bne 1b\n"
                     "2:\n\t"
                     "cmp %[n1], #0\n\t"
                     "beq 4f\n"
                     "3:\n\t"
                     "vldmia %[x]!, {s24}\n\t"
                     ECOGEAR_MV_IN_S24
                     "subs %[n1], %[n1], #1\n\t"
                     "bne 3b\n"
                     "4:\n\t"
                     "vstmia %[y], {s0-s15}"
                     : [w] "+r"(wp), [x] "+r"(xp), [n8] "+r"(n8), [n1] "+r"(n1)
                     : [b] "r"(init), [y] "r"(y), [skip] "r"(skip)
                     : "s0", "s1", "s2", "s3", "s4", "s5", "s6", "s7", "s8", "s9", "s10",
                       "s11", "s12", "s13", "s14", "s15", "s16", "s17", "s18", "s19", "s20",
                       "s21", "s22", "s23", "s24", "s25", "s26", "s27", "s28", "s29", "s30",
                       "s31", "cc", "memory");
    *w = wp;
}

/* y = b + W [xa; xb] for one block of 32 (wide) or 16 outputs, sixteen at a time: the
 * second segment starts from the first's sums in y. *w is advanced past the block. */
ECOGEAR_HOT_INLINE void ecogear_rt_block_mvfp(const float **w, const float *b, const float *xa,
                                              int32_t na, const float *xb, int32_t nb, float *y,
                                              int wide)
{
    int32_t h;
    for (h = 0; h < ((wide != 0) ? 32 : 16); h += 16) {
        const float *wp = *w + h;
        ecogear_rt_half_mvfp(&wp, b + h, xa, na, y + h, wide);
        if (nb > 0) {
            ecogear_rt_half_mvfp(&wp, y + h, xb, nb, y + h, wide);
        }
    }
    *w += (na + nb) * ((wide != 0) ? 32 : 16);
}
#define ecogear_rt_block32(w, b, xa, na, xb, nb, y, t) ecogear_rt_block_mvfp(w, b, xa, na, xb, nb, y, 1)
#define ecogear_rt_block16(w, b, xa, na, xb, nb, y, t) ecogear_rt_block_mvfp(w, b, xa, na, xb, nb, y, 0)
#else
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
#endif

/* The blocks of a layer: y = b + W [xa; xb] (and, act_tanh != 0 where ECOGEAR_A64_FUSED_TANH,
 * tanh of it in the registers). */
ECOGEAR_HOT_INLINE void ecogear_rt_blocks(const float *w, const float *b, const float *xa,
                                     int32_t na, const float *xb, int32_t nb, float *y,
                                     int32_t n_out16, int act_tanh)
{
    int32_t o;
    (void)act_tanh; /* read by the AArch64 blocks only */
    for (o = 0; o + 32 <= n_out16; o += 32) {
        ecogear_rt_block32(&w, b + o, xa, na, xb, nb, y + o, act_tanh);
    }
    if (o < n_out16) {
        ecogear_rt_block16(&w, b + o, xa, na, xb, nb, y + o, act_tanh);
    }
}

/* y = b + W [xa; xb] for a blocked layer whose input is two segments (layer 1: speeds and
 * accelerations, so they need no copy); n_out16 = outputs rounded up to 16. */
ECOGEAR_HOT_INLINE void ecogear_rt_dense2(const float *w, const float *b, const float *xa,
                                     int32_t na, const float *xb, int32_t nb, float *y,
                                     int32_t n_out16)
{
    ecogear_rt_blocks(w, b, xa, na, xb, nb, y, n_out16, 0);
}

/* y = b + W x for a blocked layer; n_out16 = outputs rounded up to 16 (b and y that long). */
ECOGEAR_HOT_INLINE void ecogear_rt_dense(const float *w, const float *b, const float *x, float *y,
                                    int32_t n_out16, int32_t n_in)
{
    ecogear_rt_dense2(w, b, x, n_in, x, 0, y, n_out16);
}

#if ECOGEAR_MVFP_TANH
/* tanh of sR in place (a macro per register, as ECOGEAR_MV_IN_SR): ecogear_rt_tanhf's Horner
 * scheme fused (VFMA), the p and q chains interleaved. The coefficients (s0-s10) are reloaded by one VLDM for each input, since VFMA
 * overwrites its addend; the clamps stay in s11 and s12. VMINNM/VMAXNM clamp as the ternaries
 * do, but for NaN, which they map to the clamp (+-1 out): no NaN reaches a hidden layer, as
 * the guard refuses non-finite inputs and the weights are finite. */
#define ECOGEAR_MV_TANH_S16                                                                   \
    "vldmia %[k], {s0-s10}\n\t"                                                               \
    "vminnm.f32 s14, s16, s11\n\t"                                                            \
    "vmaxnm.f32 s14, s14, s12\n\t"                                                            \
    "vmul.f32 s13, s14, s14\n\t"                                                              \
    "vfma.f32 s1, s0, s13\n\tvfma.f32 s8, s7, s13\n\t"                                        \
    "vfma.f32 s2, s1, s13\n\tvfma.f32 s9, s8, s13\n\t"                                        \
    "vfma.f32 s3, s2, s13\n\tvfma.f32 s10, s9, s13\n\t"                                       \
    "vfma.f32 s4, s3, s13\n\tvfma.f32 s5, s4, s13\n\t"                                        \
    "vfma.f32 s6, s5, s13\n\t"                                                                \
    "vmul.f32 s6, s6, s14\n\t"                                                                \
    "vdiv.f32 s16, s6, s10\n\t"
#define ECOGEAR_MV_TANH_S17                                                                   \
    "vldmia %[k], {s0-s10}\n\t"                                                               \
    "vminnm.f32 s14, s17, s11\n\t"                                                            \
    "vmaxnm.f32 s14, s14, s12\n\t"                                                            \
    "vmul.f32 s13, s14, s14\n\t"                                                              \
    "vfma.f32 s1, s0, s13\n\tvfma.f32 s8, s7, s13\n\t"                                        \
    "vfma.f32 s2, s1, s13\n\tvfma.f32 s9, s8, s13\n\t"                                        \
    "vfma.f32 s3, s2, s13\n\tvfma.f32 s10, s9, s13\n\t"                                       \
    "vfma.f32 s4, s3, s13\n\tvfma.f32 s5, s4, s13\n\t"                                        \
    "vfma.f32 s6, s5, s13\n\t"                                                                \
    "vmul.f32 s6, s6, s14\n\t"                                                                \
    "vdiv.f32 s17, s6, s10\n\t"
#define ECOGEAR_MV_TANH_S18                                                                   \
    "vldmia %[k], {s0-s10}\n\t"                                                               \
    "vminnm.f32 s14, s18, s11\n\t"                                                            \
    "vmaxnm.f32 s14, s14, s12\n\t"                                                            \
    "vmul.f32 s13, s14, s14\n\t"                                                              \
    "vfma.f32 s1, s0, s13\n\tvfma.f32 s8, s7, s13\n\t"                                        \
    "vfma.f32 s2, s1, s13\n\tvfma.f32 s9, s8, s13\n\t"                                        \
    "vfma.f32 s3, s2, s13\n\tvfma.f32 s10, s9, s13\n\t"                                       \
    "vfma.f32 s4, s3, s13\n\tvfma.f32 s5, s4, s13\n\t"                                        \
    "vfma.f32 s6, s5, s13\n\t"                                                                \
    "vmul.f32 s6, s6, s14\n\t"                                                                \
    "vdiv.f32 s18, s6, s10\n\t"
#define ECOGEAR_MV_TANH_S19                                                                   \
    "vldmia %[k], {s0-s10}\n\t"                                                               \
    "vminnm.f32 s14, s19, s11\n\t"                                                            \
    "vmaxnm.f32 s14, s14, s12\n\t"                                                            \
    "vmul.f32 s13, s14, s14\n\t"                                                              \
    "vfma.f32 s1, s0, s13\n\tvfma.f32 s8, s7, s13\n\t"                                        \
    "vfma.f32 s2, s1, s13\n\tvfma.f32 s9, s8, s13\n\t"                                        \
    "vfma.f32 s3, s2, s13\n\tvfma.f32 s10, s9, s13\n\t"                                       \
    "vfma.f32 s4, s3, s13\n\tvfma.f32 s5, s4, s13\n\t"                                        \
    "vfma.f32 s6, s5, s13\n\t"                                                                \
    "vmul.f32 s6, s6, s14\n\t"                                                                \
    "vdiv.f32 s19, s6, s10\n\t"
#define ECOGEAR_MV_TANH_S20                                                                   \
    "vldmia %[k], {s0-s10}\n\t"                                                               \
    "vminnm.f32 s14, s20, s11\n\t"                                                            \
    "vmaxnm.f32 s14, s14, s12\n\t"                                                            \
    "vmul.f32 s13, s14, s14\n\t"                                                              \
    "vfma.f32 s1, s0, s13\n\tvfma.f32 s8, s7, s13\n\t"                                        \
    "vfma.f32 s2, s1, s13\n\tvfma.f32 s9, s8, s13\n\t"                                        \
    "vfma.f32 s3, s2, s13\n\tvfma.f32 s10, s9, s13\n\t"                                       \
    "vfma.f32 s4, s3, s13\n\tvfma.f32 s5, s4, s13\n\t"                                        \
    "vfma.f32 s6, s5, s13\n\t"                                                                \
    "vmul.f32 s6, s6, s14\n\t"                                                                \
    "vdiv.f32 s20, s6, s10\n\t"
#define ECOGEAR_MV_TANH_S21                                                                   \
    "vldmia %[k], {s0-s10}\n\t"                                                               \
    "vminnm.f32 s14, s21, s11\n\t"                                                            \
    "vmaxnm.f32 s14, s14, s12\n\t"                                                            \
    "vmul.f32 s13, s14, s14\n\t"                                                              \
    "vfma.f32 s1, s0, s13\n\tvfma.f32 s8, s7, s13\n\t"                                        \
    "vfma.f32 s2, s1, s13\n\tvfma.f32 s9, s8, s13\n\t"                                        \
    "vfma.f32 s3, s2, s13\n\tvfma.f32 s10, s9, s13\n\t"                                       \
    "vfma.f32 s4, s3, s13\n\tvfma.f32 s5, s4, s13\n\t"                                        \
    "vfma.f32 s6, s5, s13\n\t"                                                                \
    "vmul.f32 s6, s6, s14\n\t"                                                                \
    "vdiv.f32 s21, s6, s10\n\t"
#define ECOGEAR_MV_TANH_S22                                                                   \
    "vldmia %[k], {s0-s10}\n\t"                                                               \
    "vminnm.f32 s14, s22, s11\n\t"                                                            \
    "vmaxnm.f32 s14, s14, s12\n\t"                                                            \
    "vmul.f32 s13, s14, s14\n\t"                                                              \
    "vfma.f32 s1, s0, s13\n\tvfma.f32 s8, s7, s13\n\t"                                        \
    "vfma.f32 s2, s1, s13\n\tvfma.f32 s9, s8, s13\n\t"                                        \
    "vfma.f32 s3, s2, s13\n\tvfma.f32 s10, s9, s13\n\t"                                       \
    "vfma.f32 s4, s3, s13\n\tvfma.f32 s5, s4, s13\n\t"                                        \
    "vfma.f32 s6, s5, s13\n\t"                                                                \
    "vmul.f32 s6, s6, s14\n\t"                                                                \
    "vdiv.f32 s22, s6, s10\n\t"
#define ECOGEAR_MV_TANH_S23                                                                   \
    "vldmia %[k], {s0-s10}\n\t"                                                               \
    "vminnm.f32 s14, s23, s11\n\t"                                                            \
    "vmaxnm.f32 s14, s14, s12\n\t"                                                            \
    "vmul.f32 s13, s14, s14\n\t"                                                              \
    "vfma.f32 s1, s0, s13\n\tvfma.f32 s8, s7, s13\n\t"                                        \
    "vfma.f32 s2, s1, s13\n\tvfma.f32 s9, s8, s13\n\t"                                        \
    "vfma.f32 s3, s2, s13\n\tvfma.f32 s10, s9, s13\n\t"                                       \
    "vfma.f32 s4, s3, s13\n\tvfma.f32 s5, s4, s13\n\t"                                        \
    "vfma.f32 s6, s5, s13\n\t"                                                                \
    "vmul.f32 s6, s6, s14\n\t"                                                                \
    "vdiv.f32 s23, s6, s10\n\t"
#endif

/* y = tanh(y) in place, n a multiple of 16. */
ECOGEAR_HOT_INLINE void ecogear_rt_tanh_inplace(float *y, int32_t n)
{
    int32_t i;
#if ECOGEAR_A64 && defined(__GNUC__)
    /* The NEON tanh's Estrin scheme (ecogear_rt_tanhq_with) in assembly, two quads per pass.
     * FMLA overwrites its addend, so the five addends are loaded afresh for each quad,
     * broadcast, by one LD4R and one LD1R: GCC hoists them out of the loop and copies each
     * (a MOV per addend, and more with LD4R's register tuples). The multipliers are lanes of
     * v4 and v5, the clamps v6 and v7. */
    const float *k = ecogear_rt_tanh_k64;
    float *yp = y;
    int64_t n8 = (int64_t)n / 8;
    (void)i;
    __asm__ volatile(
        "ldp q4, q5, [%[k], #32]\n\t"
        "dup v6.4s, v5.s[2]\n\t"
        "dup v7.4s, v5.s[3]\n"
        "1:\n\t"
        "ldp q0, q1, [%[y]]\n\t"
        "ld4r {v16.4s-v19.4s}, [%[k]]\n\t"
        "ld4r {v24.4s-v27.4s}, [%[k]]\n\t"
        "ld1r {v20.4s}, [%[k4]]\n\t"
        "ld1r {v28.4s}, [%[k4]]\n\t"
        "fmin v0.4s, v0.4s, v6.4s\n\t"
        "fmin v1.4s, v1.4s, v6.4s\n\t"
        "fmax v0.4s, v0.4s, v7.4s\n\t"
        "fmax v1.4s, v1.4s, v7.4s\n\t"
        "fmul v2.4s, v0.4s, v0.4s\n\t"
        "fmul v3.4s, v1.4s, v1.4s\n\t"
        "fmul v21.4s, v2.4s, v2.4s\n\t"
        "fmul v29.4s, v3.4s, v3.4s\n\t"
        "fmla v16.4s, v2.4s, v4.s[0]\n\t"
        "fmla v24.4s, v3.4s, v4.s[0]\n\t"
        "fmla v17.4s, v2.4s, v4.s[1]\n\t"
        "fmla v25.4s, v3.4s, v4.s[1]\n\t"
        "fmla v18.4s, v2.4s, v4.s[2]\n\t"
        "fmla v26.4s, v3.4s, v4.s[2]\n\t"
        "fmla v19.4s, v2.4s, v5.s[0]\n\t"
        "fmla v27.4s, v3.4s, v5.s[0]\n\t"
        "fmla v20.4s, v2.4s, v5.s[1]\n\t"
        "fmla v28.4s, v3.4s, v5.s[1]\n\t"
        "fmla v18.4s, v21.4s, v4.s[3]\n\t"
        "fmla v26.4s, v29.4s, v4.s[3]\n\t"
        "fmla v19.4s, v21.4s, v20.4s\n\t"
        "fmla v27.4s, v29.4s, v28.4s\n\t"
        "fmla v17.4s, v21.4s, v18.4s\n\t"
        "fmla v25.4s, v29.4s, v26.4s\n\t"
        "fmla v16.4s, v21.4s, v17.4s\n\t"
        "fmla v24.4s, v29.4s, v25.4s\n\t"
        "fmul v16.4s, v16.4s, v0.4s\n\t"
        "fmul v24.4s, v24.4s, v1.4s\n\t"
        "fdiv v0.4s, v16.4s, v19.4s\n\t"
        "fdiv v1.4s, v24.4s, v27.4s\n\t"
        "stp q0, q1, [%[y]], #32\n\t"
        "subs %[n8], %[n8], #1\n\t"
        "b.ne 1b"
        : [y] "+r"(yp), [n8] "+r"(n8)
        : [k] "r"(k), [k4] "r"(k + 4)
        : "v0", "v1", "v2", "v3", "v4", "v5", "v6", "v7", "v16", "v17", "v18", "v19", "v20",
          "v21", "v24", "v25", "v26", "v27", "v28", "v29", "cc", "memory");
#elif ECOGEAR_USE_NEON
    const ecogear_rt_tanhq_k k = ecogear_rt_tanhq_consts();
    /* Four quads per iteration, one after the other: the empty asm keeps GCC from
     * interleaving them, which runs out of registers and spills. */
    for (i = 0; i < n; i += 16) {
        vst1q_f32(y + i, ecogear_rt_tanhq_with(vld1q_f32(y + i), &k));
        ECOGEAR_SCHED_BARRIER();
        vst1q_f32(y + i + 4, ecogear_rt_tanhq_with(vld1q_f32(y + i + 4), &k));
        ECOGEAR_SCHED_BARRIER();
        vst1q_f32(y + i + 8, ecogear_rt_tanhq_with(vld1q_f32(y + i + 8), &k));
        ECOGEAR_SCHED_BARRIER();
        vst1q_f32(y + i + 12, ecogear_rt_tanhq_with(vld1q_f32(y + i + 12), &k));
    }
#elif ECOGEAR_USE_SSE2
    for (i = 0; i < n; i += 4) {
        _mm_storeu_ps(y + i, ecogear_rt_tanh_sse(_mm_loadu_ps(y + i)));
    }
#elif ECOGEAR_MVFP_TANH
    /* The coefficients in the order Horner's scheme uses them, then the clamps. */
    static const float k[13] = {ECOGEAR_TANH_A13, ECOGEAR_TANH_A11, ECOGEAR_TANH_A9,
                                ECOGEAR_TANH_A7,  ECOGEAR_TANH_A5,  ECOGEAR_TANH_A3,
                                ECOGEAR_TANH_A1,  ECOGEAR_TANH_B6,  ECOGEAR_TANH_B4,
                                ECOGEAR_TANH_B2,  ECOGEAR_TANH_B0,  ECOGEAR_TANH_CLAMP,
                                -ECOGEAR_TANH_CLAMP};
    float *yp = y;
    int32_t n8 = n / 8;
    (void)i;
    __asm__ volatile("vldmia %[k], {s0-s12}\n"
                     "1:\n\t"
                     "vldmia %[y], {s16-s23}\n\t"
                     ECOGEAR_MV_TANH_S16 ECOGEAR_MV_TANH_S17 ECOGEAR_MV_TANH_S18
                     ECOGEAR_MV_TANH_S19 ECOGEAR_MV_TANH_S20 ECOGEAR_MV_TANH_S21
                     ECOGEAR_MV_TANH_S22 ECOGEAR_MV_TANH_S23
                     "vstmia %[y]!, {s16-s23}\n\t"
                     "subs %[n8], %[n8], #1\n\t"
                     "bne 1b"
                     : [y] "+r"(yp), [n8] "+r"(n8)
                     : [k] "r"(k)
                     : "s0", "s1", "s2", "s3", "s4", "s5", "s6", "s7", "s8", "s9", "s10",
                       "s11", "s12", "s13", "s14", "s16", "s17", "s18", "s19", "s20", "s21",
                       "s22", "s23", "cc", "memory");
#else
    for (i = 0; i < n; ++i) {
        y[i] = ecogear_rt_tanhf(y[i]);
    }
#endif
}

/* y = tanh(b + W [xa; xb]): where ECOGEAR_A64_FUSED_TANH the tanh in each block's registers
 * (no store and reload, no loop of its own), elsewhere the dense layer, then the tanh pass. */
ECOGEAR_HOT_INLINE void ecogear_rt_dense2_tanh(const float *w, const float *b, const float *xa,
                                          int32_t na, const float *xb, int32_t nb, float *y,
                                          int32_t n_out16)
{
    ecogear_rt_blocks(w, b, xa, na, xb, nb, y, n_out16, 1);
#if !ECOGEAR_A64_FUSED_TANH
    ecogear_rt_tanh_inplace(y, n_out16);
#endif
}

ECOGEAR_HOT_INLINE void ecogear_rt_dense_tanh(const float *w, const float *b, const float *x,
                                         float *y, int32_t n_out16, int32_t n_in)
{
    ecogear_rt_dense2_tanh(w, b, x, n_in, x, 0, y, n_out16);
}

/* z[0] = bias[0] + r0 . x and z[1] = bias[1] + r1 . x, sharing the loads of x; the NEON path takes 16
 * at a time and finishes the rest in scalar. */
static inline void ecogear_rt_dot2(const float *r0, const float *r1, const float *x, int32_t n,
                                   const float bias[2], float z[2])
{
    int32_t i = 0;
    float s0 = 0.0f, s1 = 0.0f;
#if ECOGEAR_USE_NEON
    const int32_t n16 = n - n % 16;
    const float *p0 = r0, *p1 = r1, *px = x;
    float32x4_t a0 = vdupq_n_f32(0.0f), a1 = vdupq_n_f32(0.0f);
    float32x2_t h;
    for (i = 0; i < n16; i += 16) {
        const float32x4x4_t v = ecogear_rt_ld4q(&px);
        const float32x4x4_t w0 = ecogear_rt_ld4q(&p0);
        const float32x4x4_t w1 = ecogear_rt_ld4q(&p1);
        a0 = ECOGEAR_FMAQ(a0, w0.val[0], v.val[0]);
        a1 = ECOGEAR_FMAQ(a1, w1.val[0], v.val[0]);
        a0 = ECOGEAR_FMAQ(a0, w0.val[1], v.val[1]);
        a1 = ECOGEAR_FMAQ(a1, w1.val[1], v.val[1]);
        a0 = ECOGEAR_FMAQ(a0, w0.val[2], v.val[2]);
        a1 = ECOGEAR_FMAQ(a1, w1.val[2], v.val[2]);
        a0 = ECOGEAR_FMAQ(a0, w0.val[3], v.val[3]);
        a1 = ECOGEAR_FMAQ(a1, w1.val[3], v.val[3]);
    }
    /* lanes: (a0 lo + a0 hi) and (a1 lo + a1 hi), then one pairwise add gives both sums */
    h = vpadd_f32(vadd_f32(vget_low_f32(a0), vget_high_f32(a0)),
                  vadd_f32(vget_low_f32(a1), vget_high_f32(a1)));
    s0 = vget_lane_f32(h, 0);
    s1 = vget_lane_f32(h, 1);
    i = n16;
#elif ECOGEAR_USE_SSE2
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
#elif ECOGEAR_USE_MVFP
    /* fused, in input order: eight inputs and eight weights of each row per VLDM */
    const float *p0 = r0, *p1 = r1, *px = x;
    int32_t n8 = n / 8;
    __asm__ volatile("cmp %[n8], #0\n\t"
                     "beq 2f\n"
                     "1:\n\t"
                     "vldmia %[x]!, {s8-s15}\n\t"
                     "vldmia %[p0]!, {s16-s23}\n\t"
                     "vldmia %[p1]!, {s24-s31}\n\t"
                     "vfma.f32 %[s0], s16, s8\n\tvfma.f32 %[s1], s24, s8\n\t"
                     "vfma.f32 %[s0], s17, s9\n\tvfma.f32 %[s1], s25, s9\n\t"
                     "vfma.f32 %[s0], s18, s10\n\tvfma.f32 %[s1], s26, s10\n\t"
                     "vfma.f32 %[s0], s19, s11\n\tvfma.f32 %[s1], s27, s11\n\t"
                     "vfma.f32 %[s0], s20, s12\n\tvfma.f32 %[s1], s28, s12\n\t"
                     "vfma.f32 %[s0], s21, s13\n\tvfma.f32 %[s1], s29, s13\n\t"
                     "vfma.f32 %[s0], s22, s14\n\tvfma.f32 %[s1], s30, s14\n\t"
                     "vfma.f32 %[s0], s23, s15\n\tvfma.f32 %[s1], s31, s15\n\t"
                     "subs %[n8], %[n8], #1\n\t"
                     "bne 1b\n"
                     "2:"
                     : [x] "+r"(px), [p0] "+r"(p0), [p1] "+r"(p1), [n8] "+r"(n8),
                       [s0] "+t"(s0), [s1] "+t"(s1)
                     :
                     : "s8", "s9", "s10", "s11", "s12", "s13", "s14", "s15", "s16", "s17",
                       "s18", "s19", "s20", "s21", "s22", "s23", "s24", "s25", "s26", "s27",
                       "s28", "s29", "s30", "s31", "cc", "memory");
    i = n - n % 8;
#endif
    for (; i < n; ++i) {
        s0 = r0[i] * x[i] + s0;
        s1 = r1[i] * x[i] + s1;
    }
    z[0] = s0 + bias[0]; /* read here, after the loop: passed as values they are spilled */
    z[1] = s1 + bias[1];
}

/* bias + row . x, for an odd row out: the lane order of ecogear_rt_dot2's sums. */
static inline float ecogear_rt_dot(const float *row, const float *x, int32_t n, float bias)
{
    int32_t i = 0;
    float s = 0.0f;
#if ECOGEAR_USE_NEON
    const int32_t n16 = n - n % 16;
    const float *p = row, *px = x;
    float32x4_t a = vdupq_n_f32(0.0f);
    float32x2_t h;
    for (i = 0; i < n16; i += 16) {
        const float32x4x4_t v = ecogear_rt_ld4q(&px);
        const float32x4x4_t w = ecogear_rt_ld4q(&p);
        a = ECOGEAR_FMAQ(a, w.val[0], v.val[0]);
        a = ECOGEAR_FMAQ(a, w.val[1], v.val[1]);
        a = ECOGEAR_FMAQ(a, w.val[2], v.val[2]);
        a = ECOGEAR_FMAQ(a, w.val[3], v.val[3]);
    }
    h = vadd_f32(vget_low_f32(a), vget_high_f32(a));
    s = vget_lane_f32(vpadd_f32(h, h), 0);
    i = n16;
#elif ECOGEAR_USE_SSE2
    const int32_t n4 = n - n % 4;
    __m128 a = _mm_setzero_ps(), lo;
    for (i = 0; i < n4; i += 4) {
        a = _mm_add_ps(a, _mm_mul_ps(_mm_loadu_ps(row + i), _mm_loadu_ps(x + i)));
    }
    /* lo = (a_0 + a_2, a_1 + a_3, ..), then lane 0 + lane 1 */
    lo = _mm_add_ps(a, _mm_movehl_ps(a, a));
    s = _mm_cvtss_f32(_mm_add_ps(lo, _mm_shuffle_ps(lo, lo, _MM_SHUFFLE(1, 1, 1, 1))));
    i = n4;
#elif ECOGEAR_USE_MVFP
    const float *p = row, *px = x;
    int32_t n8 = n / 8;
    __asm__ volatile("cmp %[n8], #0\n\t"
                     "beq 2f\n"
                     "1:\n\t"
                     "vldmia %[x]!, {s8-s15}\n\t"
                     "vldmia %[p]!, {s16-s23}\n\t"
                     "vfma.f32 %[s], s16, s8\n\tvfma.f32 %[s], s17, s9\n\t"
                     "vfma.f32 %[s], s18, s10\n\tvfma.f32 %[s], s19, s11\n\t"
                     "vfma.f32 %[s], s20, s12\n\tvfma.f32 %[s], s21, s13\n\t"
                     "vfma.f32 %[s], s22, s14\n\tvfma.f32 %[s], s23, s15\n\t"
                     "subs %[n8], %[n8], #1\n\t"
                     "bne 1b\n"
                     "2:"
                     : [x] "+r"(px), [p] "+r"(p), [n8] "+r"(n8), [s] "+t"(s)
                     :
                     : "s8", "s9", "s10", "s11", "s12", "s13", "s14", "s15", "s16", "s17",
                       "s18", "s19", "s20", "s21", "s22", "s23", "cc", "memory");
    i = n - n % 8;
#endif
    for (; i < n; ++i) {
        s = row[i] * x[i] + s;
    }
    return s + bias;
}

/* Input guard: true if every speed[k] lies in [0, top] and every accel[k] in [-amax, amax];
 * NaN fails. NEON compares the bit patterns as integers: GCC 12 lowers NEON float compares
 * to scalar VFP code unless unsafe float optimisations are on. For non-negative floats the
 * order of the bits is the order of the values and NaNs sort above +Inf; -0.0 (0x80000000)
 * counts as 0. */
static inline bool ecogear_rt_inputs_ok(const float *speed, const float *accel, int32_t n,
                                        float top, float amax)
{
    int32_t k = 0;
    bool ok = true;
#if ECOGEAR_USE_NEON
    const uint32x4_t vt = vreinterpretq_u32_f32(vdupq_n_f32(top));
    const uint32x4_t va = vreinterpretq_u32_f32(vdupq_n_f32(amax));
    const uint32x4_t neg0 = vdupq_n_u32(0x80000000u), abs_mask = vdupq_n_u32(0x7fffffffu);
    uint32x4_t m = vdupq_n_u32(0xffffffffu);
    uint32x2_t r;
    /* the quads end at a bound computed once (GCC 12 with a known n >= 16 misreads a
     * `k + 4 <= n` loop's exit as overflowing k and refuses the tail loop) */
    const int32_t quads = n - (n % 4);
    for (; k < quads; k += 4) {
        const uint32x4_t s = vreinterpretq_u32_f32(vld1q_f32(&speed[k]));
        const uint32x4_t c = vreinterpretq_u32_f32(vld1q_f32(&accel[k]));
        m = vandq_u32(m, vorrq_u32(vcleq_u32(s, vt), vceqq_u32(s, neg0)));
        m = vandq_u32(m, vcleq_u32(vandq_u32(c, abs_mask), va));
    }
    r = vpmin_u32(vget_low_u32(m), vget_high_u32(m));
    ok = vget_lane_u32(vpmin_u32(r, r), 0) != 0u;
#endif
    for (; k < n; ++k) {
        if (!((speed[k] >= 0.0f) && (speed[k] <= top) && (accel[k] >= -amax) &&
              (accel[k] <= amax))) {
            ok = false;
        }
    }
    return ok;
}

#endif /* ECOGEAR_KERNELS_H */
