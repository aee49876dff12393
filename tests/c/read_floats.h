/* Shared by the test programs that read windows from stdin: n float32 values given as hex
 * bit patterns (exact, whatever the platform's printf/scanf do with decimals). */
#ifndef ECOGEAR_TEST_READ_FLOATS_H
#define ECOGEAR_TEST_READ_FLOATS_H

#include <stdint.h>
#include <stdio.h>
#include <string.h>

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

#endif
