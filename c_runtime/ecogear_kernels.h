/*
 * ecogear runtime: dense-layer kernels, a bounded-error tanh and the input guard for
 * generated controllers. This header picks the instruction set and holds what every path
 * shares; each path is one header of its own:
 *   ecogear_kernels_neon.h      NEON, AArch32 and AArch64 alike, with
 *     ecogear_kernels_neon_a32.h  ... what is AArch32's (VMLA by lane, VLDM loads)
 *     ecogear_kernels_neon_a64.h  ... what is AArch64's (FMLA by element, LD1, the tanh
 *                                     in assembly, fused into the dense blocks with GCC)
 *   ecogear_kernels_mvfp.h      M-profile FPv4/FPv5 (Cortex-M4F/M7/M33), inline assembly
 *   ecogear_kernels_sse2.h      x86-64 host builds
 *   ecogear_kernels_portable.h  scalar C for any other target (or -DECOGEAR_PORTABLE)
 *   ecogear_kernels_scalar.h    the scalar tanh and the scalar ends every path shares
 * Each path defines ecogear_rt_block32/16, ecogear_rt_tanh_inplace, ecogear_rt_dot2 and
 * ecogear_rt_dot (NEON also ecogear_rt_inputs_ok); the layers built on them are here.
 * The *_regs.h headers are generated (python/ecogear/codegen/kernel_regs.py).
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

/* The paths: NEON intrinsics (ARM A-profile), SSE2 intrinsics (x86-64 host builds: GCC keeps
 * a vectorised accumulator array in memory, about 17,000 instructions per call), M-profile
 * VFP assembly (below), and portable scalar C for any other target. -DECOGEAR_PORTABLE forces
 * the scalar path (tested). */
#if (defined(__ARM_NEON) || defined(__ARM_NEON__)) && !defined(ECOGEAR_PORTABLE)
#include <arm_neon.h>
#define ECOGEAR_USE_NEON 1
#else
#define ECOGEAR_USE_NEON 0
#endif
#if ECOGEAR_USE_NEON && defined(__aarch64__)
#define ECOGEAR_A64 1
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

#include "ecogear_kernels_scalar.h"
#if ECOGEAR_USE_NEON
#include "ecogear_kernels_neon.h"
#elif ECOGEAR_USE_SSE2
#include "ecogear_kernels_sse2.h"
#elif ECOGEAR_USE_MVFP
#include "ecogear_kernels_mvfp.h"
#else
#include "ecogear_kernels_portable.h"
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

#if !ECOGEAR_USE_NEON
/* Input guard: true if every speed[k] lies in [0, top] and every accel[k] in [-amax, amax];
 * NaN fails (NEON has a vector guard of its own: ecogear_kernels_neon.h). */
static inline bool ecogear_rt_inputs_ok(const float *speed, const float *accel, int32_t n,
                                        float top, float amax)
{
    return ecogear_rt_inputs_rest(speed, accel, 0, n, top, amax, true);
}
#endif

#endif /* ECOGEAR_KERNELS_H */
