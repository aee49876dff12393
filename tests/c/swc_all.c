/* Reads windows from stdin, one record per line: current gear, then N speeds, N
 * accelerations and N grades as float32 hex bit patterns; for each, runs the AUTOSAR
 * runnable over the test RTE and calls the library on the same inputs, and prints
 * "swc_status swc_gear lib_status lib_gear" (swc_gear -1: nothing written to NextGear).
 * With an argument (a float32 hex bit pattern), the parameter port's shift margin is that,
 * for the runnable and the library alike (built with -DSWC_CAL for a --calibration build). */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "Rte_ecogear_swc.h"
#include "ecogear_controller.h"
#include "read_floats.h"

#define N ECOGEAR_HORIZON
#define STATE ecogear_rte_test

int main(int argc, char **argv)
{
    float speed[N], accel[N], grade[N];
    int gear;
#ifdef SWC_CAL
    ecogear_cal cal;
    cal.shift_margin = ecogear_calibration.shift_margin;
    cal.top_speed_mps = ecogear_calibration.top_speed_mps;
    cal.max_accel_mps2 = ecogear_calibration.max_accel_mps2;
    cal.max_grade = ecogear_calibration.max_grade;
    if (argc > 1) {
        uint32_t b = (uint32_t)strtoul(argv[1], NULL, 16);
        memcpy(&cal.shift_margin, &b, sizeof b);
    }
    STATE.Calibration_cal.shift_margin = cal.shift_margin;
    STATE.Calibration_cal.top_speed_mps = cal.top_speed_mps;
    STATE.Calibration_cal.max_accel_mps2 = cal.max_accel_mps2;
    STATE.Calibration_cal.max_grade = cal.max_grade;
#else
    (void)argc;
    (void)argv;
#endif
    while (scanf("%d", &gear) == 1) {
        int32_t next = -1;
        ecogear_status st;
        if (!read_floats(speed, N) || !read_floats(accel, N) || !read_floats(grade, N)) {
            return 2;
        }
        ecogear_rte_test_deliver(speed, accel, grade, (sint32)gear);
        ecogear_swc_Run();
        if (STATE.writes_Status_status != 1) {
            return 3;
        }
#ifdef SWC_CAL
        st = ecogear_step_cal(speed, accel, grade, (int32_t)gear, &next, NULL, &cal);
#else
        st = ecogear_step_graded(speed, accel, grade, (int32_t)gear, &next);
#endif
        printf("%d %d %d %d\n", (int)STATE.Status_status,
               STATE.writes_NextGear_gear == 1 ? (int)STATE.NextGear_gear : -1, (int)st,
               (int)next);
    }
    return 0;
}
