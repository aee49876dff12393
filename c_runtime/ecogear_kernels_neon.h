/*
 * ecogear runtime: the NEON kernels (ecogear_kernels.h picks them where the compiler targets
 * NEON), what AArch32 and AArch64 share; what differs is in ecogear_kernels_neon_a32.h and
 * ecogear_kernels_neon_a64.h (the multiply-add by lane, the loads, the tanh pass).
 */
#ifndef ECOGEAR_KERNELS_NEON_H
#define ECOGEAR_KERNELS_NEON_H

#if ECOGEAR_A64
#include "ecogear_kernels_neon_a64.h"
#else
#include "ecogear_kernels_neon_a32.h"
#endif

/* v + a * b and v - a * b, fused where the FPU has VFMA (VFPv4: Cortex-A7/A15/A17; A64); on
 * NEON without VFPv4 (Cortex-A8/A9, -mfpu=neon) vfmaq_f32 does not exist, and a multiply then
 * an add (VMLA, VMLS) takes its place: one more rounding, within the self-test's bounds. */
#if ECOGEAR_A64 || defined(__ARM_FEATURE_FMA)
#define ECOGEAR_FMAQ(v, a, b) vfmaq_f32((v), (a), (b))
#define ECOGEAR_FMSQ(v, a, b) vfmsq_f32((v), (a), (b))
#else
#define ECOGEAR_FMAQ(v, a, b) vmlaq_f32((v), (a), (b))
#define ECOGEAR_FMSQ(v, a, b) vmlsq_f32((v), (a), (b))
#endif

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

/* A += (16 weights at W) * X[L], W advanced. */
#define ECOGEAR_MLA16(A, W, X, L)                                                             \
    do {                                                                                      \
        const float32x4x4_t w_ = ecogear_rt_ld4q(&(W));                                       \
        (A).val[0] = ECOGEAR_VMLAQ_LANE((A).val[0], w_.val[0], X, L);                         \
        (A).val[1] = ECOGEAR_VMLAQ_LANE((A).val[1], w_.val[1], X, L);                         \
        (A).val[2] = ECOGEAR_VMLAQ_LANE((A).val[2], w_.val[2], X, L);                         \
        (A).val[3] = ECOGEAR_VMLAQ_LANE((A).val[3], w_.val[3], X, L);                         \
    } while (0)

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

#if !ECOGEAR_NEON_ASM_TANH
/* y = tanh(y) in place, n a multiple of 16. */
ECOGEAR_HOT_INLINE void ecogear_rt_tanh_inplace(float *y, int32_t n)
{
    int32_t i;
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
}
#endif

/* z[0] = bias[0] + r0 . x and z[1] = bias[1] + r1 . x, sharing the loads of x: 16 at a
 * time, the rest in scalar. */
static inline void ecogear_rt_dot2(const float *r0, const float *r1, const float *x, int32_t n,
                                   const float bias[2], float z[2])
{
    int32_t i;
    float s0, s1;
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
    ecogear_rt_dot2_rest(r0, r1, x, i, n, s0, s1, bias, z);
}

/* bias + row . x, for an odd row out: the lane order of ecogear_rt_dot2's sums. */
static inline float ecogear_rt_dot(const float *row, const float *x, int32_t n, float bias)
{
    int32_t i;
    float s;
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
    return ecogear_rt_dot_rest(row, x, i, n, s, bias);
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
    const bool ok = vget_lane_u32(vpmin_u32(r, r), 0) != 0u;
    return ecogear_rt_inputs_rest(speed, accel, k, n, top, amax, ok);
}

#endif /* ECOGEAR_KERNELS_NEON_H */
