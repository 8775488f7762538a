/* COBS as docs/protocol.md section 2 defines it: runs cut at each zero, a code byte
 * len(run)+1 before each run, code 0xFF for a run of 254 with no implied zero after it. */
#include "cobs.h"

size_t cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t cap)
{
    size_t out = 0, code_at = 0;
    uint8_t code = 1;
    if (cap == 0)
        return 0;
    out = 1; /* room for the first code byte */
    for (size_t i = 0; i < len; i++) {
        if (src[i] == 0) {
            dst[code_at] = code;
            code_at = out++;
            code = 1;
            if (out > cap)
                return 0;
        } else {
            if (out >= cap)
                return 0;
            dst[out++] = src[i];
            if (++code == 0xFF) {
                dst[code_at] = code;
                code = 1;
                /* a new block starts only if more data follows (Python's split does the same
                 * for a run of exactly 254 at the end: it writes a final code 0x01) */
                code_at = out++;
                if (out > cap)
                    return 0;
            }
        }
    }
    dst[code_at] = code;
    return out;
}

int cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t cap)
{
    size_t i = 0, out = 0;
    while (i < len) {
        uint8_t code = src[i];
        if (code == 0 || i + code > len)
            return -1;
        for (size_t k = 1; k < code; k++) {
            uint8_t b = src[i + k];
            if (b == 0 || out >= cap)
                return -1;
            dst[out++] = b;
        }
        i += code;
        if (code < 0xFF && i < len) {
            if (out >= cap)
                return -1;
            dst[out++] = 0;
        }
    }
    return (int)out;
}
