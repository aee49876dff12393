/* Reads measured signals from stdin, one record per line: current gear, speed now and last
 * acceleration as float32 hex bit patterns; prints the predicted window (2N float32 hex bit
 * patterns) and "status gear" of ecogear_step_measured per record. Built for the host and
 * for ARM, so the two outputs can be compared with each other and with Python. */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "ecogear_controller.h"
#include "read_floats.h"

#define N ECOGEAR_HORIZON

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
    int gear, k;
    while (scanf("%d", &gear) == 1) {
        float signals[2]; /* speed now, last acceleration */
        int32_t next = -1;
        ecogear_status st;
        if (!read_floats(signals, 2) ||
            ecogear_predict(signals[0], signals[1], speed, accel) != ECOGEAR_OK) {
            return 2;
        }
        for (k = 0; k < N; ++k) {
            printf("%08x ", bits(speed[k]));
        }
        for (k = 0; k < N; ++k) {
            printf("%08x ", bits(accel[k]));
        }
        st = ecogear_step_measured(signals[0], signals[1], flat, (int32_t)gear, &next);
        printf("%d %d\n", (int)st, (int)next);
    }
    return 0;
}
