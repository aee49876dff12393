/*
 * ecogear runtime: what the NEON kernels (ecogear_kernels_neon.h) do differently on AArch64:
 * FMLA by element (A64 has no non-fused vector multiply-add), the loads (LD1), and with GCC
 * the tanh pass in assembly, fused into the dense blocks (ECOGEAR_A64_FUSED_TANH).
 */
#ifndef ECOGEAR_KERNELS_NEON_A64_H
#define ECOGEAR_KERNELS_NEON_A64_H

#include "ecogear_kernels_neon_a64_regs.h" /* ECOGEAR_A64_TANH_A01..A67 */

/* v + a * b (by lane): FMLA, the only vector multiply-add A64 has */
#define ECOGEAR_VMLAQ(v, a, b) vfmaq_f32((v), (a), (b))
#define ECOGEAR_VMLAQ_LANE(v, a, b, l) vfmaq_lane_f32((v), (a), (b), (l))

#if defined(__GNUC__) && !defined(__clang__)
/* AArch64, GCC: four quads in one post-indexed LD1. GCC 12 keeps vld1q_f32_x4's address in
 * a register of its own per load (one ADD each, 1 in 5 instructions of a dense layer). */
static inline float32x4x4_t ecogear_rt_ld4q(const float **p)
{
    float32x4x4_t r;
    __asm__("ld1 {%S0.4s - %V0.4s}, [%1], #64" : "=w"(r), "+r"(*p) : "m"(*(const float(*)[16]) * p));
    return r;
}
#else
static inline float32x4x4_t ecogear_rt_ld4q(const float **p)
{
    const float32x4x4_t r = vld1q_f32_x4(*p);
    *p += 16;
    return r;
}
#endif

/* AArch64, GCC: hides a pointer's value, so that the inputs are loaded where they are used.
 * Otherwise GCC hoists layer 1's inputs out of the loop over blocks as 16 lane broadcasts
 * (DUP), which leaves too few registers for the block and costs copies and spills. */
#if defined(__GNUC__)
#define ECOGEAR_OPAQUE(p) __asm__("" : "+r"(p))
#else
#define ECOGEAR_OPAQUE(p) ((void)0)
#endif

/* Four inputs x[0..3] (one quad) into the block's 16 (A) or 32 (A, B) accumulators. */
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

#if defined(__GNUC__)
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
/* ECOGEAR_A64_TANH_A01, _A23, _A45, _A67: ecogear_kernels_neon_a64_regs.h */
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

/* the tanh pass in assembly with GCC and clang (else ecogear_kernels_neon.h's intrinsics) */
#if defined(__GNUC__)
#define ECOGEAR_NEON_ASM_TANH 1

/* y = tanh(y) in place, n a multiple of 16. */
ECOGEAR_HOT_INLINE void ecogear_rt_tanh_inplace(float *y, int32_t n)
{
    /* The NEON tanh's Estrin scheme (ecogear_rt_tanhq_with) in assembly, two quads per pass.
     * FMLA overwrites its addend, so the five addends are loaded afresh for each quad,
     * broadcast, by one LD4R and one LD1R: GCC hoists them out of the loop and copies each
     * (a MOV per addend, and more with LD4R's register tuples). The multipliers are lanes of
     * v4 and v5, the clamps v6 and v7. */
    const float *k = ecogear_rt_tanh_k64;
    float *yp = y;
    int64_t n8 = (int64_t)n / 8;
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
}
#else
#define ECOGEAR_NEON_ASM_TANH 0
#endif

#endif /* ECOGEAR_KERNELS_NEON_A64_H */
