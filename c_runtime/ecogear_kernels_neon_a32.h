/*
 * ecogear runtime: what the NEON kernels (ecogear_kernels_neon.h) do differently on AArch32:
 * the multiply-accumulate by lane (VMLA), the loads (VLDM), four inputs into a block.
 */
#ifndef ECOGEAR_KERNELS_NEON_A32_H
#define ECOGEAR_KERNELS_NEON_A32_H

/* v + a * b (by lane): VMLA, a multiply then an add (ARMv7 has no by-lane VFMA) */
#define ECOGEAR_VMLAQ(v, a, b) vmlaq_f32((v), (a), (b))
#define ECOGEAR_VMLAQ_LANE(v, a, b, l) vmlaq_lane_f32((v), (a), (b), (l))

#if defined(__GNUC__) && !defined(__clang__)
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

/* (AArch64 hides a pointer's value from GCC here: ecogear_kernels_neon_a64.h) */
#define ECOGEAR_OPAQUE(p) ((void)0)

/* Four inputs x[0..3] (one quad) into the block's 16 (A) or 32 (A, B) accumulators: two
 * lanes of each half of the quad, VMLA by lane. */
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

/* the tanh pass: ecogear_kernels_neon.h's intrinsics (ecogear_rt_tanhq_with) */
#define ECOGEAR_NEON_ASM_TANH 0

#endif /* ECOGEAR_KERNELS_NEON_A32_H */
