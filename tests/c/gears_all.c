/* Reads windows from stdin, one record per line: current gear, then N speeds and N
 * accelerations (and, built with -DGEARS_GRADED for a grade model, N grades) as float32 hex
 * bit patterns; prints "status gear" per record. Built for the host and for a cross target,
 * so the two outputs can be compared, and run under qemu with an exec log to count the
 * instructions of every call. */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "ecogear_controller.h"
#include "read_floats.h"

#define N ECOGEAR_HORIZON

int main(void)
{
    float speed[N], accel[N];
#ifdef GEARS_GRADED
    float grade[N];
#endif
    int gear;
    while (scanf("%d", &gear) == 1) {
        int32_t next = -1;
        ecogear_status st;
        if (!read_floats(speed, N) || !read_floats(accel, N)) {
            return 2;
        }
#ifdef GEARS_GRADED
        if (!read_floats(grade, N)) {
            return 2;
        }
        st = ecogear_step_graded(speed, accel, grade, (int32_t)gear, &next);
#else
        st = ecogear_step(speed, accel, (int32_t)gear, &next);
#endif
        printf("%d %d\n", (int)st, (int)next);
    }
    return 0;
}
