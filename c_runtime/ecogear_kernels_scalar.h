/*
 * ecogear runtime: the scalar pieces every kernel path shares (included by
 * ecogear_kernels.h): the bounded-error tanh, and the scalar ends of the dot products, the
 * tanh pass and the input guard, which each path finishes with where its vector code stops.
 */
#ifndef ECOGEAR_KERNELS_SCALAR_H
#define ECOGEAR_KERNELS_SCALAR_H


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

/* y[0..n) = tanh(y[0..n)), one at a time (the paths without a vector tanh). */
ECOGEAR_HOT_INLINE void ecogear_rt_tanh_each(float *y, int32_t n)
{
    int32_t i;
    for (i = 0; i < n; ++i) {
        y[i] = ecogear_rt_tanhf(y[i]);
    }
}

/* The scalar end of ecogear_rt_dot2 from input i on, given the sums so far: z[0] = bias[0]
 * + s0 + r0[i..n) . x[i..n), z[1] likewise. */
ECOGEAR_HOT_INLINE void ecogear_rt_dot2_rest(const float *r0, const float *r1, const float *x,
                                             int32_t i0, int32_t n, float s0, float s1,
                                             const float bias[2], float z[2])
{
    int32_t i;
    float a0 = s0, a1 = s1;
    for (i = i0; i < n; ++i) {
        a0 = r0[i] * x[i] + a0;
        a1 = r1[i] * x[i] + a1;
    }
    z[0] = a0 + bias[0]; /* read here, after the loop: passed as values they are spilled */
    z[1] = a1 + bias[1];
}

/* The scalar end of ecogear_rt_dot from input i on: bias + s + row[i..n) . x[i..n). */
ECOGEAR_HOT_INLINE float ecogear_rt_dot_rest(const float *row, const float *x, int32_t i0,
                                             int32_t n, float s, float bias)
{
    int32_t i;
    float a = s;
    for (i = i0; i < n; ++i) {
        a = row[i] * x[i] + a;
    }
    return a + bias;
}

/* The input guard from point k0 on, given the verdict so far: false if a speed[k] lies
 * outside [0, top] or an accel[k] outside [-amax, amax]; NaN fails. */
ECOGEAR_HOT_INLINE bool ecogear_rt_inputs_rest(const float *speed, const float *accel,
                                               int32_t k0, int32_t n, float top, float amax,
                                               bool ok_so_far)
{
    int32_t k;
    bool ok = ok_so_far;
    for (k = k0; k < n; ++k) {
        if (!((speed[k] >= 0.0f) && (speed[k] <= top) && (accel[k] >= -amax) &&
              (accel[k] <= amax))) {
            ok = false;
        }
    }
    return ok;
}

#endif /* ECOGEAR_KERNELS_SCALAR_H */
