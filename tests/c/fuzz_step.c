/* libFuzzer harness for a generated controller (prefix ecogear): the input bytes become the
 * speed and acceleration previews (any float bit patterns: NaN, Inf, denormals, huge) and a
 * current gear (any int32), and every status must be one of the defined ones with a valid
 * gear. Built with clang -fsanitize=fuzzer,address,undefined; abort() reports a finding.
 * With -DECOGEAR_FUZZ_MAIN it is a plain program instead (for valgrind): it replays the
 * files named on the command line, then COUNT pseudo-random inputs. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "ecogear_controller.h"

#define N ECOGEAR_HORIZON
#define G ECOGEAR_NUM_GEARS

static int in_range(const float *s, const float *a)
{
    int k;
    for (k = 0; k < N; ++k) {
        if (!(s[k] >= 0.0f && s[k] <= ECOGEAR_TOP_SPEED_MPS) ||
            !(a[k] >= -ECOGEAR_MAX_ACCEL_MPS2 && a[k] <= ECOGEAR_MAX_ACCEL_MPS2)) {
            return 0;
        }
    }
    return 1;
}

static int grades_in_range(const float *grade)
{
    int k;
    for (k = 0; k < N; ++k) {
        if (!(grade[k] >= -0.5f && grade[k] <= 0.5f)) {
            return 0;
        }
    }
    return 1;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    float speed[N], accel[N], grade[N], scores[N * G];
    int32_t gear = 0, next = -7;
    ecogear_status st;
    int k;
    if (size < sizeof speed + sizeof accel + sizeof gear) {
        return 0;
    }
    memcpy(speed, data, sizeof speed);
    memcpy(accel, data + sizeof speed, sizeof accel);
    memcpy(&gear, data + sizeof speed + sizeof accel, sizeof gear);
    if (size & 1u) { /* odd sizes: a valid gear, so the network path is exercised too */
        gear = (int32_t)((uint32_t)gear % G);
    }
    st = ecogear_step(speed, accel, gear, &next);
    if (gear < 0 || gear >= G) {
        if (st != ECOGEAR_ERR_ARG || next != -7) abort();
        return 0;
    }
    if (!in_range(speed, accel)) {
        if (st != ECOGEAR_HELD || next != gear) abort();
    } else if (!((st == ECOGEAR_OK || st == ECOGEAR_SHIELDED) && next >= 0 && next < G)) {
        abort();
    }
    if (size >= sizeof speed + sizeof accel + sizeof gear + sizeof grade) {
        int32_t next_g = -7;
        memcpy(grade, data + sizeof speed + sizeof accel + sizeof gear, sizeof grade);
        st = ecogear_step_graded(speed, accel, grade, gear, &next_g);
        if (!in_range(speed, accel) || !grades_in_range(grade)) {
            if (st != ECOGEAR_HELD || next_g != gear) abort();
        } else if (!((st == ECOGEAR_OK || st == ECOGEAR_SHIELDED) && next_g >= 0 && next_g < G)) {
            abort();
        }
    }
    st = ecogear_plan(speed, accel, gear, scores);
    if (st == ECOGEAR_OK) {
        for (k = 0; k < N * G; ++k) {
            if (!isfinite(scores[k])) abort();
        }
    } else if (st != ECOGEAR_HELD) {
        abort();
    }
    return 0;
}

#ifdef ECOGEAR_FUZZ_MAIN
#include <stdio.h>

int main(int argc, char **argv)
{
    uint8_t buf[4096];
    uint32_t x = 2463534242u;
    long count = 0, i;
    int a;
    for (a = 1; a < argc; ++a) {
        if (strncmp(argv[a], "COUNT=", 6) == 0) {
            count = strtol(argv[a] + 6, 0, 10);
        } else {
            FILE *f = fopen(argv[a], "rb");
            size_t n;
            if (f == 0) {
                return 2;
            }
            n = fread(buf, 1, sizeof buf, f);
            fclose(f);
            (void)LLVMFuzzerTestOneInput(buf, n);
        }
    }
    for (i = 0; i < count; ++i) {
        size_t k, n = 68u + (size_t)(i & 1);
        for (k = 0; k < n; ++k) { /* xorshift32 bytes: any float bit pattern */
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            buf[k] = (uint8_t)(x >> 24);
        }
        (void)LLVMFuzzerTestOneInput(buf, n);
    }
    printf("replayed %d files and %ld random inputs\n", argc - 1, count);
    return 0;
}
#endif
