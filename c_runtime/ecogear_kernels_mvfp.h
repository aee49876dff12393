/*
 * ecogear runtime: the M-profile kernels (ecogear_kernels.h picks them for an ARM M-profile
 * core with a single-precision FPU of 32 registers and VFMA: Cortex-M4F, M7, M33, ...): the
 * dense blocks and the output rows in inline assembly, weights loaded by VLDM in blocks of
 * 8, the accumulators held in registers; the tanh in assembly too where the FPU is FPv5
 * (ECOGEAR_MVFP_TANH), else the scalar C tanh.
 */
#ifndef ECOGEAR_KERNELS_MVFP_H
#define ECOGEAR_KERNELS_MVFP_H

/* ECOGEAR_MV_IN_SR: one input (register sR of s24-s31) times the 16 weights at [w] (two VLDM
 * of 8, w advanced, then past the other half of a 32-wide block: skip bytes) into the
 * accumulators s0-s15, fused (VFMA), each output in input order as the portable path.
 * ECOGEAR_MV_TANH_SR: tanh of sR (s16-s23) in place: ecogear_rt_tanhf's Horner scheme fused
 * (VFMA), the p and q chains interleaved. The coefficients (s0-s10) are reloaded by one VLDM
 * for each input, since VFMA overwrites its addend; the clamps stay in s11 and s12.
 * VMINNM/VMAXNM clamp as the ternaries do, but for NaN, which they map to the clamp (+-1
 * out): no NaN reaches a hidden layer, as the guard refuses non-finite inputs and the
 * weights are finite. */
#include "ecogear_kernels_mvfp_regs.h"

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

/* y = tanh(y) in place, n a multiple of 16. */
ECOGEAR_HOT_INLINE void ecogear_rt_tanh_inplace(float *y, int32_t n)
{
#if ECOGEAR_MVFP_TANH
    /* The coefficients in the order Horner's scheme uses them, then the clamps. */
    static const float k[13] = {ECOGEAR_TANH_A13, ECOGEAR_TANH_A11, ECOGEAR_TANH_A9,
                                ECOGEAR_TANH_A7,  ECOGEAR_TANH_A5,  ECOGEAR_TANH_A3,
                                ECOGEAR_TANH_A1,  ECOGEAR_TANH_B6,  ECOGEAR_TANH_B4,
                                ECOGEAR_TANH_B2,  ECOGEAR_TANH_B0,  ECOGEAR_TANH_CLAMP,
                                -ECOGEAR_TANH_CLAMP};
    float *yp = y;
    int32_t n8 = n / 8;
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
    ecogear_rt_tanh_each(y, n);
#endif
}

/* z[0] = bias[0] + r0 . x and z[1] = bias[1] + r1 . x, sharing the loads of x: eight at a
 * time, the rest in scalar. */
static inline void ecogear_rt_dot2(const float *r0, const float *r1, const float *x, int32_t n,
                                   const float bias[2], float z[2])
{
    int32_t i;
    float s0 = 0.0f, s1 = 0.0f;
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
    ecogear_rt_dot2_rest(r0, r1, x, i, n, s0, s1, bias, z);
}

/* bias + row . x, for an odd row out: the order of ecogear_rt_dot2's sums. */
static inline float ecogear_rt_dot(const float *row, const float *x, int32_t n, float bias)
{
    int32_t i;
    float s = 0.0f;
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
    return ecogear_rt_dot_rest(row, x, i, n, s, bias);
}

#endif /* ECOGEAR_KERNELS_MVFP_H */
