/* Consistent Overhead Byte Stuffing (Cheshire & Baker 1999), bounded buffers only. */
#ifndef TEAPLUCK_COBS_H
#define TEAPLUCK_COBS_H
#include <stddef.h>
#include <stdint.h>

/* Encode len bytes of src into dst (capacity cap). Returns the encoded length (no
 * delimiter), or 0 if dst is too small. The output holds no 0x00. */
size_t cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t cap);

/* Decode len bytes of src (no delimiter) into dst (capacity cap). Returns the decoded
 * length, or -1 if src is not valid COBS or does not fit. */
int cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t cap);

#endif
