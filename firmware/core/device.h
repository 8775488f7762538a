/* The device side of docs/protocol.md: framing, session, watchdog, ACK/NAK with
 * de-duplication, FORCE and STATUS streams, faults and the e-stop, over motion.h.
 *
 * One fw_t holds everything (statically allocated by the caller: no heap anywhere).
 * Contexts: the ISRs call fw_isr_*; the main loop calls fw_poll() as often as it can. */
#ifndef TEAPLUCK_DEVICE_H
#define TEAPLUCK_DEVICE_H
#include <stdbool.h>
#include <stdint.h>
#include "fw_config.h"
#include "motion.h"

/* latched faults (bit = FAULT code) */
#define FLT_WATCHDOG      1u
#define FLT_ESTOP         2u
#define FLT_DRIVER        3u
#define FLT_ADC_SATURATED 4u
#define FLT_RX_OVERFLOW   5u
#define FLT_OVERFORCE     6u

typedef struct {
    uint16_t raw;
    uint32_t t_us;
} fw_sample_t;

typedef struct {
    /* counters (all saturate at 2^32 - 1 in practice never reached) */
    uint32_t frames_in, crc_errors, malformed, bytes_dropped, overlong;
    uint32_t rx_overflow_bytes, tx_dropped_frames, adc_overflow, frames_out;
    uint32_t retransmits, watchdog_trips, faults_sent;
} fw_counters_t;

typedef struct {
    /* UART receive ring: written by fw_isr_uart_rx, read by fw_poll */
    uint8_t rx_ring[FW_RX_RING];
    volatile uint32_t rx_head, rx_tail;
    /* the frame being collected (COBS, before its 0x00) */
    uint8_t acc[FW_MAX_COBS];
    uint16_t acc_len;
    bool acc_overlong;
    /* UART transmit ring: whole encoded frames, read by fw_isr_uart_tx */
    uint8_t tx_ring[FW_TX_RING];
    volatile uint32_t tx_head, tx_tail;
    uint16_t tx_seq;
    /* ADC samples: written by fw_isr_adc, read by fw_poll */
    fw_sample_t adc[FW_ADC_RING];
    volatile uint32_t adc_head, adc_tail;
    /* session */
    bool session;
    uint32_t latched;         /* bit (1 << code) per latched FAULT code */
    uint32_t last_rx_us;
    uint32_t watchdog_us;     /* FW_WATCHDOG_US; the host build's tests may widen it */
    bool have_last;
    uint16_t last_seq;
    uint8_t last_reply[4];    /* the answer to last_seq: ACK (3 bytes) or NAK (4) */
    uint8_t last_reply_type, last_reply_len;
    /* streams */
    uint32_t force_hz, status_hz, period_us, batch, status_period_us, next_status_us;
    fw_sample_t pend[8];
    float pend_n[8];
    uint8_t npend;
    uint32_t rate_req;        /* force rate the ADC should run at (0: unchanged) */
    /* calibration */
    double gain, zero;
    uint16_t tare_hist[FW_TARE_SAMPLES];
    uint8_t tare_n, tare_i;
    uint8_t sat_run;
    uint32_t rx_overflow_reported, inputs_last;
    uint32_t now_us;
    /* protocol version 2: the guarded close and the force limit */
    uint8_t max_protocol;     /* the highest version this device speaks (1 or 2) */
    uint8_t version;          /* the session's */
    uint8_t guard_mask;       /* motors of the running guarded close (0: none) */
    double guard_force_n;
    double limit_n;           /* 0: no limit (a version 1 session) */
    uint16_t last_raw;
    double last_newtons;
    motion_t mo;
    fw_counters_t c;
} fw_t;

void fw_init(fw_t *fw);

/* ISR entry points (board or host HAL) */
void fw_isr_uart_rx(fw_t *fw, uint8_t byte);
bool fw_isr_uart_tx(fw_t *fw, uint8_t *byte);  /* false: nothing to send */
void fw_isr_adc(fw_t *fw, uint16_t raw);
void fw_isr_step(fw_t *fw);

/* Main loop: handles every received frame and ADC sample so far. Bounded: at most
 * FW_RX_RING bytes and FW_ADC_RING samples per call. */
void fw_poll(fw_t *fw);

/* For the host build and tests: feed one decoded-and-checked receive chunk directly. */
void fw_rx_bytes(fw_t *fw, const uint8_t *data, uint32_t len);

/* The LED pattern's state: 0 off (no session), 1 session, 2 latched fault. */
int fw_led_state(const fw_t *fw);

#endif
