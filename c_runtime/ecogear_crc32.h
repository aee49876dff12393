/*
 * ecogear runtime: CRC-32 for the routine's integrity check (PREFIX_integrity).
 *
 * CRC-32/ISO-HDLC (IEEE 802.3, zlib.crc32): reflected polynomial 0xEDB88320, initial value
 * and final XOR 0xFFFFFFFF. Four bits at a time from a 16-entry table (64 bytes of flash
 * against a byte table's 1 KiB); the check runs at start-up and every N ticks, off the
 * per-call path. The generator computes the reference value from the literals it writes.
 */
#ifndef ECOGEAR_CRC32_H
#define ECOGEAR_CRC32_H

#include <stdint.h>

#define ECOGEAR_CRC32_INIT 0xFFFFFFFFu

static inline uint32_t ecogear_crc32_nibble(uint32_t crc)
{
    static const uint32_t k_table[16] = {
        0x00000000u, 0x1DB71064u, 0x3B6E20C8u, 0x26D930ACu, 0x76DC4190u, 0x6B6B51F4u,
        0x4DB26158u, 0x5005713Cu, 0xEDB88320u, 0xF00F9344u, 0xD6D6A3E8u, 0xCB61B38Cu,
        0x9B64C2B0u, 0x86D3D2D4u, 0xA00AE278u, 0xBDBDF21Cu};
    return (crc >> 4) ^ k_table[crc & 15u];
}

/* The running CRC over `size` bytes at `data` (volatile: calibration memory is read as the
 * calibration tool left it, not as the compiler assumed). The caller passes an object's
 * address as a pointer to its bytes (unsigned char: MISRA C 11.3's exception). */
static inline uint32_t ecogear_crc32_update(uint32_t crc, const volatile uint8_t *data,
                                            uint32_t size)
{
    uint32_t c = crc;
    uint32_t i;
    for (i = 0u; i < size; ++i) {
        c ^= (uint32_t)data[i];
        c = ecogear_crc32_nibble(c);
        c = ecogear_crc32_nibble(c);
    }
    return c;
}

static inline uint32_t ecogear_crc32_final(uint32_t crc)
{
    return crc ^ 0xFFFFFFFFu;
}

#endif /* ECOGEAR_CRC32_H */
