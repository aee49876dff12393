/* Reads measured signals from stdin, one record per line: current gear, speed now and last
 * acceleration as float32 hex bit patterns; prints the predicted window (2N float32 hex bit
 * patterns) and "status gear" of ecogear_step_measured per record. Built for the host and
 * for ARM, so the two outputs can be compared with each other and with Python. */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "ecogear_controller.h"

#define N ECOGEAR_HORIZON

static float read_float(int *ok)
{
    unsigned int u;
    uint32_t b;
    float f = 0.0f;
    if (scanf("%x", &u) != 1) {
        *ok = 0;
        return f;
    }
    b = (uint32_t)u;
    memcpy(&f, &b, sizeof b);
    return f;
}

static unsigned int bits(float f)
{
    uint32_t b;
    memcpy(&b, &f, sizeof b);
    return (unsigned int)b;
}

int main(void)
{
    float speed[N], accel[N];
    const float flat[N] = { 0 };
    int gear, k, ok = 1;
    while (scanf("%d", &gear) == 1) {
        const float now = read_float(&ok), last = read_float(&ok);
        int32_t next = -1;
        ecogear_status st;
        if (!ok || ecogear_predict(now, last, speed, accel) != ECOGEAR_OK) {
            return 2;
        }
        for (k = 0; k < N; ++k) {
            printf("%08x ", bits(speed[k]));
        }
        for (k = 0; k < N; ++k) {
            printf("%08x ", bits(accel[k]));
        }
        st = ecogear_step_measured(now, last, flat, (int32_t)gear, &next);
        printf("%d %d\n", (int)st, (int)next);
    }
    return 0;
}
