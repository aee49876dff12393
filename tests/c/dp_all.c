/* Reads windows from stdin, one record per line: current gear, held steps, then N speeds,
 * N accelerations and N grades as float32 hex bit patterns; prints "status plan... objective"
 * per record from the generated DP routine's PREFIX_dp_solve. Built for the host and for a
 * target (the Cortex-M7's float DP), so both can be compared with the Python DP. */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "ecogear_controller.h"

#define N ECOGEAR_HORIZON

static int read_floats(float *out, int n)
{
    int k;
    for (k = 0; k < n; ++k) {
        unsigned int u;
        uint32_t b;
        if (scanf("%x", &u) != 1) {
            return 0;
        }
        b = (uint32_t)u;
        memcpy(&out[k], &b, sizeof b);
    }
    return 1;
}

int main(void)
{
    float speed[N], accel[N], grade[N];
    int gear, held;
    while (scanf("%d %d", &gear, &held) == 2 && read_floats(speed, N) &&
           read_floats(accel, N) && read_floats(grade, N)) {
        int32_t plan[N];
        double obj = 0.0;
        int k;
        const ecogear_status st = ecogear_dp_solve(speed, accel, grade, gear, held, plan, &obj);
        printf("%d", (int)st);
        for (k = 0; k < N; ++k) {
            printf(" %d", (int)plan[k]);
        }
        printf(" %.17g\n", obj);
    }
    return 0;
}
