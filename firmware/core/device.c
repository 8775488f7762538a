/* The protocol's device side (see device.h and docs/protocol.md). drivers/emulator.py is
 * the reference: the order of the checks in execute(), the tick order in tick() and the
 * fault texts follow it, so that the same frames in give the same frames out. */
#include "device.h"
#include <math.h>
#include <stdatomic.h>
#include <string.h>
#include "../hal/hal.h"
#include "cobs.h"
#include "crc16.h"
#include "wire.h"

enum {
    T_HELLO = 0x01, T_SET_RATE = 0x02, T_SET_CAL = 0x03, T_HEARTBEAT = 0x04, T_PING = 0x05,
    T_MOVE_TO = 0x10, T_VELOCITY = 0x11, T_SYNC_PULL = 0x12, T_STOP = 0x13, T_ESTOP = 0x14,
    T_HOME = 0x15, T_TARE = 0x16, T_GUARDED_CLOSE = 0x17, T_SET_FORCE_LIMIT = 0x18,
    T_CLEAR_FAULT = 0x19,
    T_HELLO_REPLY = 0x81, T_ACK = 0x82, T_NAK = 0x83, T_FORCE = 0x84, T_STATUS = 0x85,
    T_FAULT = 0x86, T_PONG = 0x87, T_GUARD_DONE = 0x88
};
enum { G_REACHED = 1, G_LIMIT = 2, G_STALLED = 3, G_CANCELLED = 4 };
enum {
    E_OK = 0, E_BAD_LENGTH = 1, E_UNKNOWN_TYPE = 2, E_BAD_MOTOR = 3, E_SPEED_RANGE = 4,
    E_POSITION_RANGE = 5, E_RATE_RANGE = 6, E_FAULT_LATCHED = 7, E_NO_SESSION = 8,
    E_BAD_VALUE = 9, E_PROTOCOL_VERSION = 10
};

/* the protocol version that introduced a message type */
static uint8_t type_version(uint8_t t) { return (t >= 0x17u && t <= 0x19u) || t == 0x88u ? 2u : 1u; }

#define HEADER 7u
#define BARRIER() atomic_signal_fence(memory_order_seq_cst)
#define RX_OVERFLOW_REPORT_US 100000u

static bool after(uint32_t a, uint32_t b) { return (int32_t)(a - b) > 0; }

/* round(a / b) with ties to even, as Python's round() */
static uint32_t div_round_even(uint32_t a, uint32_t b)
{
    uint32_t q = a / b, r = a % b;
    if (2u * r > b || (2u * r == b && (q & 1u)))
        q++;
    return q;
}

static void set_rate(fw_t *fw, uint32_t force_hz, uint32_t status_hz, bool flush);

void fw_init(fw_t *fw)
{
    memset(fw, 0, sizeof *fw);
    motion_init(&fw->mo);
    fw->max_protocol = FW_PROTOCOL;
    fw->watchdog_us = FW_WATCHDOG_US;
    fw->gain = 200.0;
    fw->zero = 512.0;
    set_rate(fw, 1000u, 100u, false);
    fw->next_status_us = fw->status_period_us;
}

/* -- transmit ------------------------------------------------------------------------- */

static uint32_t tx_free(const fw_t *fw) { return FW_TX_RING - (fw->tx_head - fw->tx_tail); }

/* Encode and queue one frame. Stream frames only take the lower half of the ring, so that
 * answers always find room. A frame that does not fit is dropped whole and counted; its
 * sequence number is spent, so the host sees the gap. */
static void send(fw_t *fw, uint8_t type, const uint8_t *payload, uint32_t len, uint32_t t_us, bool stream)
{
    uint8_t body[FW_MAX_BODY];
    uint8_t enc[FW_MAX_COBS + 1];
    uint16_t seq = fw->tx_seq++;
    if (len > FW_MAX_BODY - HEADER - 2u) {
        fw->c.tx_dropped_frames++;
        return;
    }
    body[0] = type;
    put_u16(body + 1, seq);
    put_u32(body + 3, t_us);
    if (len)
        memcpy(body + HEADER, payload, len);
    put_u16(body + HEADER + len, crc16_ccitt(body, HEADER + len));
    size_t n = cobs_encode(body, HEADER + len + 2u, enc, sizeof enc - 1u);
    enc[n++] = 0x00;
    uint32_t need = (uint32_t)n + (stream ? FW_TX_RING / 2u : 0u);
    if (n == 1u || tx_free(fw) < need) {
        fw->c.tx_dropped_frames++;
        return;
    }
    uint32_t h = fw->tx_head;
    for (size_t i = 0; i < n; i++)
        fw->tx_ring[(h + i) & (FW_TX_RING - 1u)] = enc[i];
    BARRIER();
    fw->tx_head = h + (uint32_t)n;
    fw->c.frames_out++;
    hal_uart_kick();
}

bool fw_isr_uart_tx(fw_t *fw, uint8_t *byte)
{
    uint32_t t = fw->tx_tail;
    if (t == fw->tx_head)
        return false;
    BARRIER();
    *byte = fw->tx_ring[t & (FW_TX_RING - 1u)];
    fw->tx_tail = t + 1u;
    return true;
}

static void send_fault(fw_t *fw, uint8_t code, uint8_t detail, const char *msg, uint32_t t_us)
{
    uint8_t p[2 + 200];
    size_t n = strlen(msg);
    if (n > 200u)
        n = 200u;
    p[0] = code;
    p[1] = detail;
    memcpy(p + 2, msg, n);
    fw->c.faults_sent++;
    send(fw, T_FAULT, p, (uint32_t)(2u + n), t_us, false);
}

/* -- faults --------------------------------------------------------------------------- */

/* Latch a fault: stop at once and open both pairs (as ESTOP), then tell the host. */
static void latch(fw_t *fw, uint8_t code, uint8_t detail, const char *msg, uint32_t t_us)
{
    motion_estop(&fw->mo);
    fw->latched |= 1u << code;
    if (fw->session)
        send_fault(fw, code, detail, msg, t_us);
}

static void check_inputs(fw_t *fw, uint32_t t)
{
    uint32_t in = hal_inputs();
    if ((in & HAL_IN_ESTOP) && !(fw->latched & (1u << FLT_ESTOP)))
        latch(fw, FLT_ESTOP, 0, "e-stop input pressed: motors stopped, grippers open", t);
    for (uint8_t m = 0; m < FW_NMOTORS; m++) {
        if ((in & HAL_IN_DRVFAULT(m)) && !(fw->latched & (1u << FLT_DRIVER))) {
            static const char *const txt[FW_NMOTORS] = {
                "stepper driver a_switch reports a fault: motors stopped, grippers open",
                "stepper driver a_pull reports a fault: motors stopped, grippers open",
                "stepper driver b_switch reports a fault: motors stopped, grippers open"};
            latch(fw, FLT_DRIVER, m, txt[m], t);
        }
    }
    if (fw->session && fw->c.rx_overflow_bytes != fw->rx_overflow_reported
        && (uint32_t)(t - fw->inputs_last) >= RX_OVERFLOW_REPORT_US) {
        uint32_t lost = fw->c.rx_overflow_bytes - fw->rx_overflow_reported;
        fw->rx_overflow_reported = fw->c.rx_overflow_bytes;
        fw->inputs_last = t;
        send_fault(fw, FLT_RX_OVERFLOW, (uint8_t)(lost > 255u ? 255u : lost),
                   "receive buffer overflow: bytes lost", t);
    }
}

/* -- version 2: the guarded close and the force limit -------------------------------- */

/* "%.2f" of v into out (no printf: it would pull in most of newlib) */
static size_t fmt_2f(char *out, double v)
{
    size_t n = 0;
    char digits[24];
    if (v < 0) {
        out[n++] = '-';
        v = -v;
    }
    double r = nearbyint(v * 100.0);
    uint64_t c = r < 1e17 ? (uint64_t)r : 99999999999999999ull;
    size_t k = 0;
    do {
        digits[k++] = (char)('0' + c % 10u);
        c /= 10u;
    } while (c || k < 3);
    while (k > 2)
        out[n++] = digits[--k];
    out[n++] = '.';
    out[n++] = digits[1];
    out[n++] = digits[0];
    return n;
}

static void guard_done(fw_t *fw, uint8_t reason, uint32_t t)
{
    uint8_t p[19];
    int32_t pos[FW_NMOTORS];
    uint8_t fl[FW_NMOTORS];
    motion_status(&fw->mo, pos, fl);
    p[0] = reason;
    put_u16(p + 1, fw->last_raw);
    put_f32(p + 3, (float)fw->last_newtons);
    for (int i = 0; i < FW_NMOTORS; i++)
        put_u32(p + 7 + 4 * i, (uint32_t)pos[i]);
    send(fw, T_GUARD_DONE, p, sizeof p, t, false);
}

/* End a running guarded close that touches `mask` (GUARD_DONE cancelled); the caller's
 * command then acts on the motors. */
static void guard_cancel(fw_t *fw, uint8_t mask, uint32_t t)
{
    if (fw->guard_mask & mask) {
        fw->guard_mask = 0;
        guard_done(fw, G_CANCELLED, t);
    }
}

static void guard_end(fw_t *fw, uint8_t reason, uint32_t t)
{
    motion_halt(&fw->mo, fw->guard_mask);
    fw->guard_mask = 0;
    guard_done(fw, reason, t);
}

/* Every ADC tick of a version 2 session, after the sample: the limit, then the guard. */
static void guard_tick(fw_t *fw, uint32_t t)
{
    double f = fw->last_newtons;
    if (fw->limit_n > 0.0 && !(fw->latched & (1u << FLT_OVERFORCE)) && f > fw->limit_n) {
        char msg[64] = "force ";
        size_t n = 6;
        n += fmt_2f(msg + n, f);
        memcpy(msg + n, " N > limit ", 11);
        n += 11;
        n += fmt_2f(msg + n, fw->limit_n);
        memcpy(msg + n, " N", 3);
        latch(fw, FLT_OVERFORCE, 0, msg, t);
        guard_cancel(fw, 0x7u, t);
        return;
    }
    if (!fw->guard_mask)
        return;
    int32_t pos[FW_NMOTORS];
    uint8_t fl[FW_NMOTORS], any = 0;
    motion_status(&fw->mo, pos, fl);
    for (uint8_t i = 0; i < FW_NMOTORS; i++)
        if (fw->guard_mask >> i & 1u)
            any |= fl[i];
    if (f >= fw->guard_force_n)
        guard_end(fw, G_REACHED, t);
    else if (any & MOT_LIMIT)
        guard_end(fw, G_LIMIT, t);
    else if (any & MOT_STALLED)
        guard_end(fw, G_STALLED, t);
}

/* -- streams -------------------------------------------------------------------------- */

static void flush_force(fw_t *fw)
{
    uint8_t p[3 + 8 * 6];
    if (!fw->npend)
        return;
    put_u16(p, (uint16_t)(fw->period_us > 0xFFFFu ? 0xFFFFu : fw->period_us));
    p[2] = fw->npend;
    for (uint8_t i = 0; i < fw->npend; i++) {
        put_u16(p + 3 + 6 * i, fw->pend[i].raw);
        put_f32(p + 5 + 6 * i, fw->pend_n[i]);
    }
    if (fw->session)
        send(fw, T_FORCE, p, 3u + 6u * fw->npend, fw->pend[0].t_us, true);
    fw->npend = 0;
}

static void send_status(fw_t *fw, uint32_t t)
{
    int32_t pos[FW_NMOTORS];
    uint8_t fl[FW_NMOTORS], p[15];
    motion_status(&fw->mo, pos, fl);
    for (int i = 0; i < FW_NMOTORS; i++) {
        put_u32(p + 5 * i, (uint32_t)pos[i]);
        p[5 * i + 4] = fl[i];
    }
    send(fw, T_STATUS, p, sizeof p, t, true);
}

static void set_rate(fw_t *fw, uint32_t force_hz, uint32_t status_hz, bool flush)
{
    if (flush)
        flush_force(fw);
    fw->npend = 0;
    fw->force_hz = force_hz;
    fw->status_hz = status_hz;
    fw->period_us = div_round_even(1000000u, force_hz);
    fw->batch = (force_hz + 999u) / 1000u;
    fw->status_period_us = div_round_even(1000000u, status_hz);
    fw->rate_req = force_hz;
}

/* One ADC sample: the watchdog, the inputs, the streams (emulator's advance() order). */
static void tick(fw_t *fw, fw_sample_t s)
{
    uint32_t t = s.t_us;
    fw->now_us = t;
    if (fw->session && !(fw->latched & (1u << FLT_WATCHDOG)) && (int32_t)(t - fw->last_rx_us) > (int32_t)fw->watchdog_us) {
        fw->c.watchdog_trips++;
        latch(fw, FLT_WATCHDOG, 0, "no host frame for 250 ms: motors stopped, grippers open", t);
        guard_cancel(fw, 0x7u, t);
    }
    check_inputs(fw, t);
    if (s.raw == 0u || s.raw >= (1u << FW_ADC_BITS) - 1u) {
        if (fw->sat_run < 255u)
            fw->sat_run++;
        if (fw->sat_run == FW_ADC_SAT_SAMPLES && !(fw->latched & (1u << FLT_ADC_SATURATED)))
            latch(fw, FLT_ADC_SATURATED, 0, "strain-gauge ADC at its rail: motors stopped, grippers open", t);
    } else {
        fw->sat_run = 0;
    }
    fw->tare_hist[fw->tare_i] = s.raw;
    fw->tare_i = (uint8_t)((fw->tare_i + 1u) % FW_TARE_SAMPLES);
    if (fw->tare_n < FW_TARE_SAMPLES)
        fw->tare_n++;
    double newtons = ((double)s.raw - fw->zero) / fw->gain;
    fw->pend[fw->npend] = s;
    fw->pend_n[fw->npend] = (float)newtons;
    fw->npend++;
    if (fw->npend >= fw->batch)
        flush_force(fw);
    fw->last_raw = s.raw;
    fw->last_newtons = newtons;
    if (fw->session && fw->version >= 2u)
        guard_tick(fw, t);
    if (!after(fw->next_status_us, t)) {
        fw->next_status_us += fw->status_period_us;
        if (fw->session)
            send_status(fw, t);
    }
}

/* -- commands ------------------------------------------------------------------------- */

static bool finite_f(float f) { return isfinite(f) != 0; }

/* The emulator's _execute(): the same checks in the same order. */
static uint8_t execute(fw_t *fw, uint8_t type, const uint8_t *p)
{
    float speed = 0.0f;
    bool motion = false;
    uint32_t now = hal_micros();
    if (type_version(type) > fw->version)
        return E_PROTOCOL_VERSION;
    switch (type) {
    case T_SET_CAL:
        if (!finite_f(get_f32(p)) || !finite_f(get_f32(p + 4)))
            return E_BAD_VALUE;
        break;
    case T_MOVE_TO: speed = get_f32(p + 5); motion = true; break;
    case T_VELOCITY: speed = get_f32(p + 1); motion = true; break;
    case T_SYNC_PULL: speed = get_f32(p + 4); motion = true; break;
    case T_HOME: speed = get_f32(p); motion = true; break;
    case T_GUARDED_CLOSE:
        speed = get_f32(p + 1);
        motion = true;
        if (!finite_f(get_f32(p + 5)))
            return E_BAD_VALUE;
        break;
    case T_SET_FORCE_LIMIT:
        if (!finite_f(get_f32(p)))
            return E_BAD_VALUE;
        break;
    default: break;
    }
    if (!finite_f(speed))
        return E_BAD_VALUE;
    if (fabs((double)speed) > (double)FW_MAX_SPEED + 1e-3)
        return E_SPEED_RANGE;
    if (motion && fw->latched)
        return E_FAULT_LATCHED;
    switch (type) {
    case T_MOVE_TO: {
        int32_t pos = get_i32(p + 1);
        if (p[0] > 2u)
            return E_BAD_MOTOR;
        if (pos < 0 || pos > FW_POS_MAX)
            return E_POSITION_RANGE;
        guard_cancel(fw, (uint8_t)(1u << p[0]), now);
        motion_move_to(&fw->mo, p[0], pos, speed);
        break;
    }
    case T_VELOCITY:
        if (p[0] & ~0x7u)
            return E_BAD_MOTOR;
        guard_cancel(fw, p[0], now);
        motion_velocity(&fw->mo, p[0], speed);
        break;
    case T_SYNC_PULL:
        guard_cancel(fw, 0x3u, now);
        motion_sync_pull(&fw->mo, get_i32(p), speed);
        break;
    case T_STOP:
        if (p[0] & ~0x7u)
            return E_BAD_MOTOR;
        guard_cancel(fw, p[0], now);
        motion_stop(&fw->mo, p[0]);
        break;
    case T_ESTOP:
        guard_cancel(fw, 0x7u, now);
        motion_estop(&fw->mo);
        break;
    case T_HOME:
        guard_cancel(fw, 0x7u, now);
        motion_home(&fw->mo, speed);
        break;
    case T_GUARDED_CLOSE: {
        double force = (double)get_f32(p + 5);
        if ((p[0] & ~0x5u) || !p[0])
            return E_BAD_MOTOR;
        if (!(speed > 0.0f) || (double)speed > FW_GUARD_MAX_SPEED + 1e-3)
            return E_SPEED_RANGE;
        if (force <= 0.0 || (fw->limit_n > 0.0 && force >= fw->limit_n))
            return E_BAD_VALUE;
        guard_cancel(fw, 0x7u, now);
        fw->guard_mask = p[0];
        fw->guard_force_n = force;
        motion_velocity(&fw->mo, p[0], speed);
        break;
    }
    case T_SET_FORCE_LIMIT: {
        float lim = get_f32(p);
        if (!(lim > 0.0f))
            return E_BAD_VALUE;
        fw->limit_n = (double)lim;
        break;
    }
    case T_CLEAR_FAULT:
        if ((fw->latched & (1u << FLT_WATCHDOG))
            || ((fw->latched & (1u << FLT_OVERFORCE)) && fw->limit_n > 0.0 && fw->last_newtons > fw->limit_n))
            return E_FAULT_LATCHED;
        fw->latched &= ~(1u << FLT_OVERFORCE);
        break;
    case T_TARE: {
        if (fw->tare_n) {
            uint32_t sum = 0;
            for (uint8_t i = 0; i < fw->tare_n; i++)
                sum += fw->tare_hist[i];
            fw->zero = (double)sum / (double)fw->tare_n;
        }
        break;
    }
    case T_SET_CAL: {
        float gain = get_f32(p), zero = get_f32(p + 4);
        if (gain <= 0.0f)
            return E_BAD_VALUE;
        fw->gain = (double)gain;
        fw->zero = (double)zero;
        break;
    }
    case T_SET_RATE: {
        uint16_t fh = get_u16(p), sh = get_u16(p + 2);
        if (fh < FW_MIN_RATE_HZ || fh > FW_MAX_RATE_HZ || sh < 1u || sh > FW_MAX_STATUS_HZ)
            return E_RATE_RANGE;
        set_rate(fw, fh, sh, true);
        break;
    }
    default:
        return E_UNKNOWN_TYPE;
    }
    return E_OK;
}

/* Payload length of a type, -1 unknown; device->host types too (they get NAK unknown_type).
 * Variable lengths: *min set, returns -2. */
static int payload_len(uint8_t type, uint32_t *min)
{
    switch (type) {
    case T_HELLO: case T_STOP: return 1;
    case T_GUARDED_CLOSE: return 9;
    case T_SET_FORCE_LIMIT: return 4;
    case T_CLEAR_FAULT: return 0;
    case T_GUARD_DONE: return 19;
    case T_SET_RATE: case T_PING: case T_HOME: case T_PONG: return 4;
    case T_SET_CAL: case T_SYNC_PULL: return 8;
    case T_HEARTBEAT: case T_ESTOP: case T_TARE: return 0;
    case T_MOVE_TO: return 9;
    case T_VELOCITY: return 5;
    case T_ACK: return 3;
    case T_NAK: return 4;
    case T_STATUS: return 15;
    case T_HELLO_REPLY: *min = 11; return -2;
    case T_FAULT: *min = 2; return -2;
    case T_FORCE: *min = 9; return -2;
    default: return -1;
    }
}

static bool well_formed(uint8_t type, const uint8_t *p, uint32_t len)
{
    uint32_t min = 0;
    int want = payload_len(type, &min);
    if (want == -1)
        return false;
    if (want >= 0)
        return len == (uint32_t)want;
    if (len < min)
        return false;
    if (type == T_FORCE)
        return p[2] >= 1u && len == 3u + 6u * p[2];
    return true;
}

static void answer(fw_t *fw, uint16_t seq, uint8_t type, uint8_t err)
{
    uint8_t *r = fw->last_reply;
    put_u16(r, seq);
    r[2] = type;
    r[3] = err;
    fw->last_reply_type = err ? T_NAK : T_ACK;
    fw->last_reply_len = err ? 4u : 3u;
    fw->last_seq = seq;
    fw->have_last = true;
    send(fw, fw->last_reply_type, r, fw->last_reply_len, hal_micros(), false);
}

/* Version negotiation (protocol section 3): a version 1 device starts a session only on
 * its own version; a version 2 device on 1 or 2, in the lower of the two. */
static void hello(fw_t *fw, uint8_t version, uint32_t now)
{
    static const char name[] = FW_NAME;
    uint8_t mine = fw->max_protocol;
    uint8_t agreed = mine >= 2u && version >= 1u ? (version < mine ? version : mine) : mine;
    uint8_t p[11 + sizeof name - 1u];
    p[0] = agreed;
    p[1] = mine;
    p[2] = FW_MINOR;
    p[3] = FW_PATCH;
    put_u16(p + 4, (uint16_t)FW_MAX_RATE_HZ);
    put_u32(p + 6, (uint32_t)FW_MAX_SPEED);
    p[10] = FW_ADC_BITS;
    memcpy(p + 11, name, sizeof name - 1u);
    send(fw, T_HELLO_REPLY, p, sizeof p, now, false);
    if (version == agreed && (version == 1u || version == 2u)) {
        fw->session = true;
        fw->version = version;
        fw->latched = 0;
        fw->have_last = false;
        fw->guard_mask = 0; /* ended silently */
        fw->limit_n = version >= 2u ? FW_DEFAULT_LIMIT_N : 0.0;
        fw->rx_overflow_reported = fw->c.rx_overflow_bytes;
        motion_stop(&fw->mo, 0x7u);
    }
}

/* One frame that passed COBS and CRC. */
static void dispatch(fw_t *fw, const uint8_t *body, uint32_t n)
{
    uint8_t type = body[0];
    uint16_t seq = get_u16(body + 1);
    const uint8_t *p = body + HEADER;
    uint32_t len = n - HEADER - 2u;
    uint32_t now = hal_micros();
    if (!well_formed(type, p, len) || type_version(type) > fw->max_protocol) {
        fw->c.malformed++;
        fw->c.bytes_dropped += n;
        return;
    }
    fw->c.frames_in++;
    fw->last_rx_us = now; /* a valid host frame feeds the watchdog */
    switch (type) {
    case T_HELLO:
        hello(fw, p[0], now);
        return;
    case T_HEARTBEAT:
        return;
    case T_PING:
        send(fw, T_PONG, p, 4u, now, false);
        return;
    default:
        break;
    }
    if (type >= 0x80u) { /* a device->host type sent to the device */
        uint8_t r[4];
        put_u16(r, seq);
        r[2] = type;
        r[3] = E_UNKNOWN_TYPE;
        send(fw, T_NAK, r, 4u, now, false);
        return;
    }
    if (fw->have_last && fw->last_seq == seq) { /* a retransmission: answer again only */
        fw->c.retransmits++;
        send(fw, fw->last_reply_type, fw->last_reply, fw->last_reply_len, now, false);
        return;
    }
    answer(fw, seq, type, fw->session ? execute(fw, type, p) : (uint8_t)E_NO_SESSION);
}

static void frame_end(fw_t *fw)
{
    uint8_t body[FW_MAX_BODY];
    uint32_t n = fw->acc_len;
    bool over = fw->acc_overlong;
    fw->acc_len = 0;
    fw->acc_overlong = false;
    if (over) {
        fw->c.overlong++;
        return; /* its bytes were counted as they were dropped */
    }
    if (n == 0u)
        return; /* an empty frame (an extra delimiter) */
    int m = cobs_decode(fw->acc, n, body, sizeof body);
    if (m < (int)(HEADER + 2u) || get_u16(body + m - 2) != crc16_ccitt(body, (size_t)m - 2u)) {
        fw->c.crc_errors++;
        fw->c.bytes_dropped += n + 1u;
        return;
    }
    dispatch(fw, body, (uint32_t)m);
}

void fw_rx_bytes(fw_t *fw, const uint8_t *data, uint32_t len)
{
    for (uint32_t i = 0; i < len; i++) {
        uint8_t b = data[i];
        if (b == 0x00u) {
            frame_end(fw);
        } else if (fw->acc_overlong) {
            fw->c.bytes_dropped++;
        } else if (fw->acc_len >= FW_MAX_COBS) { /* no delimiter in time: junk */
            fw->acc_overlong = true;
            fw->c.bytes_dropped += fw->acc_len + 1u;
            fw->acc_len = 0;
        } else {
            fw->acc[fw->acc_len++] = b;
        }
    }
}

/* -- ISRs and the main loop ----------------------------------------------------------- */

void fw_isr_uart_rx(fw_t *fw, uint8_t byte)
{
    uint32_t h = fw->rx_head;
    if (h - fw->rx_tail >= FW_RX_RING) {
        fw->c.rx_overflow_bytes++;
        return;
    }
    fw->rx_ring[h & (FW_RX_RING - 1u)] = byte;
    BARRIER();
    fw->rx_head = h + 1u;
}

void fw_isr_adc(fw_t *fw, uint16_t raw)
{
    uint32_t h = fw->adc_head;
    if (h - fw->adc_tail >= FW_ADC_RING) {
        fw->c.adc_overflow++;
        return;
    }
    fw->adc[h & (FW_ADC_RING - 1u)] = (fw_sample_t){raw, hal_micros()};
    BARRIER();
    fw->adc_head = h + 1u;
}

void fw_isr_step(fw_t *fw) { motion_isr(&fw->mo); }

void fw_poll(fw_t *fw)
{
    uint8_t chunk[64];
    uint32_t budget = FW_RX_RING;
    while (budget && fw->rx_tail != fw->rx_head) {
        uint32_t n = 0, t = fw->rx_tail;
        BARRIER();
        while (n < sizeof chunk && t != fw->rx_head) {
            chunk[n++] = fw->rx_ring[t & (FW_RX_RING - 1u)];
            t++;
        }
        BARRIER();
        fw->rx_tail = t;
        fw_rx_bytes(fw, chunk, n);
        budget = budget > n ? budget - n : 0u;
    }
    for (uint32_t k = 0; k < FW_ADC_RING && fw->adc_tail != fw->adc_head; k++) {
        uint32_t t = fw->adc_tail;
        BARRIER();
        fw_sample_t s = fw->adc[t & (FW_ADC_RING - 1u)];
        BARRIER();
        fw->adc_tail = t + 1u;
        tick(fw, s);
    }
    if (fw->rate_req) {
        hal_adc_rate(fw->rate_req);
        fw->rate_req = 0;
    }
}

int fw_led_state(const fw_t *fw)
{
    if (fw->latched)
        return 2;
    return fw->session ? 1 : 0;
}
