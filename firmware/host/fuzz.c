/* A seeded random harness for the receive path (make fuzz; ASan + UBSan).
 *
 * N "frames" of hostile input, each one of: a well-formed command with random fields (NaN,
 * inf, huge speeds, bad motors, repeated sequence numbers), a frame of a random type and
 * length with a valid CRC, a valid frame with one bit flipped, random bytes, an overlong run
 * with no delimiter, a frame cut short, a flood that overruns the receive ring. Between
 * them device time passes (the step and ADC ISRs run over world.c, so commands move the
 * motors and the streams flow). Every frame the device sends is decoded and checked (COBS,
 * CRC, length), and the buffers' invariants are checked after each input. A crash,
 * a sanitizer report, a broken invariant or a hang (alarm) fails the run. */
#define _DEFAULT_SOURCE
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include "../core/cobs.h"
#include "../core/crc16.h"
#include "../core/device.h"
#include "../core/wire.h"
#include "../hal/hal.h"
#include "world.h"

static fw_t g_fw;
static world_t g_world;
static uint64_t g_us, g_next_adc = 1000;
static uint32_t g_period = 1000;
static bool g_step_on;
static uint64_t g_rng = 1;
static unsigned long g_out_frames, g_out_bad;

uint32_t hal_micros(void) { return (uint32_t)g_us; }
uint32_t hal_inputs(void) { return world_inputs(&g_world); }
void hal_step(uint8_t m, int8_t dir) { (void)world_step(&g_world, m, dir); }
void hal_step_timer(bool on) { g_step_on = on; }
void hal_drivers_enable(bool on) { (void)on; }
void hal_adc_rate(uint32_t hz) { g_period = 1000000u / hz; }
void hal_uart_kick(void) {}
void hal_led(bool on) { (void)on; }
uint32_t hal_irq_save(void) { return 0; }
void hal_irq_restore(uint32_t s) { (void)s; }

static uint32_t rnd(void)
{
    g_rng ^= g_rng << 13;
    g_rng ^= g_rng >> 7;
    g_rng ^= g_rng << 17;
    return (uint32_t)(g_rng >> 32);
}

static void fail(const char *why)
{
    fprintf(stderr, "fuzz-rx: FAIL: %s\n", why);
    abort();
}

static void check(void)
{
    const fw_t *f = &g_fw;
    if (f->rx_head - f->rx_tail > FW_RX_RING) fail("rx ring over-full");
    if (f->tx_head - f->tx_tail > FW_TX_RING) fail("tx ring over-full");
    if (f->acc_len > FW_MAX_COBS) fail("frame accumulator past its end");
    if (f->npend > 8 || f->npend >= f->batch + 1u) fail("force batch past its end");
    if (f->guard_mask & ~0x5u) fail("guarded close of a motor that cannot close");
}

/* Drain and check everything the device sent. */
static void drain(void)
{
    static uint8_t acc[512];
    static size_t n;
    uint8_t b, body[300];
    while (fw_isr_uart_tx(&g_fw, &b)) {
        if (b != 0) {
            if (n >= sizeof acc) fail("device frame without a delimiter");
            acc[n++] = b;
            continue;
        }
        int m = cobs_decode(acc, n, body, sizeof body);
        n = 0;
        g_out_frames++;
        if (m < 9 || m > 254 || get_u16(body + m - 2) != crc16_ccitt(body, (size_t)m - 2u)) {
            g_out_bad++;
            fail("the device sent a bad frame");
        }
    }
}

static void advance(uint32_t us)
{
    uint64_t until = g_us + us;
    while (g_us + 25u <= until) {
        g_us += 25u;
        if (g_step_on)
            fw_isr_step(&g_fw);
        if (g_us >= g_next_adc) {
            world_advance(&g_world, g_period / 1e6);
            fw_isr_adc(&g_fw, (uint16_t)world_read_raw(&g_world));
            fw_poll(&g_fw);
            world_stem_policy(&g_world);
            g_next_adc += g_period;
            drain();
        }
    }
}

static size_t frame(uint8_t type, uint16_t seq, const uint8_t *p, size_t len, uint8_t *out)
{
    uint8_t body[300];
    body[0] = type;
    put_u16(body + 1, seq);
    put_u32(body + 3, rnd());
    memcpy(body + 7, p, len);
    put_u16(body + 7 + len, crc16_ccitt(body, 7 + len));
    size_t n = cobs_encode(body, 9 + len, out, 300);
    out[n++] = 0;
    return n;
}

static float rnd_float(void)
{
    static const float special[] = {0.0f, -0.0f, 1e30f, -1e30f, 6000.0f, 6000.01f, 2000.0f, 4.0f, 10.0f};
    uint32_t k = rnd() % 8u;
    if (k == 0) {
        uint32_t u = rnd();
        float f;
        memcpy(&f, &u, sizeof f); /* any bit pattern: NaN, inf, denormals */
        return f;
    }
    if (k == 1)
        return special[rnd() % (sizeof special / sizeof special[0])];
    return (float)(rnd() % 8000u) - 1000.0f;
}

static const uint8_t TYPES[] = {0x01, 0x02, 0x03, 0x04, 0x05, 0x10, 0x11, 0x12, 0x13, 0x14, 0x15,
                                0x16, 0x17, 0x18, 0x19, 0x81, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88};
static const uint8_t LENS[] = {1, 4, 8, 0, 4, 9, 5, 8, 1, 0, 4, 0, 9, 4, 0, 11, 3, 4, 9, 15, 2, 4, 19};

static void deliver(const uint8_t *b, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        fw_isr_uart_rx(&g_fw, b[i]);
        if ((i & 63u) == 63u)
            fw_poll(&g_fw);
    }
    fw_poll(&g_fw);
}

static void on_alarm(int sig)
{
    (void)sig;
    static const char msg[] = "fuzz-rx: FAIL: hang (no progress before the alarm)\n";
    (void)!write(2, msg, sizeof msg - 1u);
    _exit(1);
}

int main(int argc, char **argv)
{
    unsigned long n = argc > 1 ? strtoul(argv[1], NULL, 10) : 1000000ul;
    g_rng = (argc > 2 ? strtoull(argv[2], NULL, 10) : 1u) * 0x9E3779B97F4A7C15ull | 1u;
    world_params_t wp;
    world_defaults(&wp);
    world_init(&g_world, &wp, g_rng, 0, NULL);
    fw_init(&g_fw);
    signal(SIGALRM, on_alarm);
    clock_t c0 = clock();
    uint8_t out[700], p[300];
    uint16_t seq = 0;
    for (unsigned long i = 0; i < n; i++) {
        if ((i & 0x3FFu) == 0)
            alarm(30); /* 1024 inputs in 30 s, or it is a hang */
        size_t len = 0;
        uint32_t kind = rnd() % 16u;
        if (i % 5000u == 0 || kind == 0) { /* (re)start a session, either version */
            uint8_t v = (uint8_t)(1u + rnd() % 2u);
            len = frame(0x01, ++seq, &v, 1, out);
        } else if (kind <= 7) { /* a well-formed frame, random fields */
            uint32_t t = rnd() % sizeof TYPES;
            for (unsigned k = 0; k < LENS[t]; k++)
                p[k] = (uint8_t)rnd();
            if (LENS[t] >= 5 && (rnd() & 1u)) {
                float f = rnd_float();
                memcpy(p + LENS[t] - 4, &f, 4);
            }
            if (TYPES[t] == 0x10 || TYPES[t] == 0x11 || TYPES[t] == 0x13 || TYPES[t] == 0x17)
                p[0] = (uint8_t)(rnd() % 9u);
            if (TYPES[t] == 0x84)
                p[2] = 1;
            uint16_t s = (rnd() % 4u == 0) ? seq : ++seq; /* repeats: retransmissions */
            len = frame(TYPES[t], s, p, LENS[t], out);
        } else if (kind == 8) { /* valid CRC, random type and length */
            size_t l = rnd() % 246u;
            for (size_t k = 0; k < l; k++)
                p[k] = (uint8_t)rnd();
            len = frame((uint8_t)rnd(), ++seq, p, l, out);
        } else if (kind == 9) { /* one bit flipped */
            uint8_t v = 2;
            len = frame(0x01 + (uint8_t)(rnd() % 0x19u), ++seq, &v, 1, out);
            out[rnd() % (len - 1u)] ^= (uint8_t)(1u << (rnd() % 8u));
        } else if (kind == 10) { /* random bytes, zeros included */
            len = 1u + rnd() % 300u;
            for (size_t k = 0; k < len; k++)
                out[k] = (uint8_t)rnd();
        } else if (kind == 11) { /* overlong: no delimiter for 256..699 bytes */
            len = 256u + rnd() % 444u;
            for (size_t k = 0; k < len; k++)
                out[k] = (uint8_t)(1u + rnd() % 255u);
            out[len - 1] = 0;
        } else if (kind == 12) { /* a frame cut short, then a good one */
            uint8_t tmp[300];
            size_t a = frame(0x05, ++seq, p, 4, tmp);
            size_t cut = rnd() % a;
            memcpy(out, tmp, cut);
            len = cut + frame(0x04, ++seq, p, 0, out + cut);
        } else if (kind == 13) { /* a flood past the receive ring, no poll in between */
            for (unsigned k = 0; k < FW_RX_RING + 200u; k++)
                fw_isr_uart_rx(&g_fw, (uint8_t)rnd());
            len = 0;
        } else { /* empty frames and heartbeats */
            out[0] = 0;
            len = 1u + frame(0x04, ++seq, p, 0, out + 1);
        }
        if (rnd() & 1u)
            deliver(out, len);
        else
            fw_rx_bytes(&g_fw, out, (uint32_t)len);
        check();
        advance(rnd() % 1500u);
        drain();
        check();
    }
    alarm(0);
    double s = (double)(clock() - c0) / CLOCKS_PER_SEC;
    const fw_counters_t *c = &g_fw.c;
    printf("fuzz-rx: %lu inputs in %.1f s CPU: frames in %u, crc errors %u, malformed %u, overlong %u, "
           "rx overflow %u bytes, frames out %lu (all decoded, CRC good), tx dropped %u, "
           "watchdog trips %u; no crash, no hang, no sanitizer report\n",
           n, s, c->frames_in, c->crc_errors, c->malformed, c->overlong, c->rx_overflow_bytes,
           g_out_frames, c->tx_dropped_frames, c->watchdog_trips);
    return 0;
}
