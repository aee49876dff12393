/* Reads windows from stdin, one record per line: current gear, held steps, then N speeds,
 * N accelerations and N grades as float32 hex bit patterns; prints "status plan... objective"
 * per record from the generated DP routine's PREFIX_dp_solve. Built for the host and for a
 * target (the Cortex-M7's float DP), so both can be compared with the Python DP. */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "ecogear_controller.h"
#include "read_floats.h"

#define N ECOGEAR_HORIZON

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
