/* The host build: the portable core on a pseudo-terminal, in real time, over world.c.
 *
 * Device time follows the monotonic clock; the step ISR runs at FW_STEP_HZ and the ADC ISR
 * at the force rate, both in device time, caught up after each wait. When this process was
 * descheduled for more than 20 ms, the watchdog does not count the gap (as the emulator
 * does): bytes that waited in the pty are not a silent host. Command line: docs/firmware.md. */
#define _DEFAULT_SOURCE
#define _XOPEN_SOURCE 600
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>
#include "../core/device.h"
#include "../hal/hal.h"
#include "world.h"

static fw_t g_fw;
static world_t g_world;
static uint64_t g_dev_us;        /* device time */
static uint32_t g_adc_period_us = 1000u, g_adc_next_period_us = 1000u;
static uint64_t g_next_adc_us = 1000u;
static volatile sig_atomic_t g_stop;
static uint32_t g_tx_stalled_bytes;

/* -- the HAL ----------------------------------------------------------------------------- */
uint32_t hal_micros(void) { return (uint32_t)g_dev_us; }
uint32_t hal_inputs(void) { return world_inputs(&g_world); }
void hal_step(uint8_t m, int8_t dir) { (void)world_step(&g_world, m, dir); }
static bool g_step_on;
void hal_step_timer(bool on) { g_step_on = on; }
void hal_drivers_enable(bool on) { (void)on; }
void hal_adc_rate(uint32_t rate_hz)
{
    uint32_t q = 1000000u / rate_hz, r = 1000000u % rate_hz; /* round(), ties to even, as the core */
    g_adc_next_period_us = q + (2u * r > rate_hz || (2u * r == rate_hz && (q & 1u)));
}
void hal_uart_kick(void) {}
void hal_led(bool on) { (void)on; }
uint32_t hal_irq_save(void) { return 0; }
void hal_irq_restore(uint32_t s) { (void)s; }

/* -- device time ------------------------------------------------------------------------- */

/* One ADC tick at g_dev_us: the physics in steps of at most 1 ms, then a conversion. */
static void adc_tick(void)
{
    int sub = (int)((g_adc_period_us + 999u) / 1000u);
    double dt = (double)g_adc_period_us / sub / 1e6;
    for (int i = 0; i < sub; i++)
        world_advance(&g_world, dt);
    fw_isr_adc(&g_fw, (uint16_t)world_read_raw(&g_world));
    fw_poll(&g_fw);
    world_stem_policy(&g_world);
    g_adc_period_us = g_adc_next_period_us;
}

/* Run the ISRs up to device time `until` (µs). */
static void advance_to(uint64_t until)
{
    const uint64_t step_us = 1000000u / FW_STEP_HZ;
    while (g_dev_us + step_us <= until) {
        g_dev_us += step_us;
        if (g_step_on)
            fw_isr_step(&g_fw);
        if (g_dev_us >= g_next_adc_us) {
            adc_tick();
            g_next_adc_us += g_adc_period_us;
        }
    }
}

static uint64_t mono_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

/* -- the link ------------------------------------------------------------------------------- */
static uint8_t g_out[8192];
static size_t g_out_n;

static void drain_tx(int fd, FILE *hex)
{
    uint8_t b;
    while (g_out_n < sizeof g_out && fw_isr_uart_tx(&g_fw, &b))
        g_out[g_out_n++] = b;
    if (!g_out_n)
        return;
    if (hex) {
        size_t start = 0;
        for (size_t i = 0; i < g_out_n; i++) {
            if (g_out[i] != 0)
                continue;
            fprintf(hex, "tx %u", (unsigned)g_fw.now_us);
            for (size_t k = start; k <= i; k++)
                fprintf(hex, " %02x", g_out[k]);
            fputc('\n', hex);
            start = i + 1;
        }
        memmove(g_out, g_out + start, g_out_n - start);
        g_out_n -= start;
        fflush(hex);
        return;
    }
    ssize_t n = write(fd, g_out, g_out_n);
    if (n < 0) {
        if (errno != EAGAIN && errno != EWOULDBLOCK)
            g_out_n = 0; /* nobody there: the bytes are lost, as on a real link */
        else
            g_tx_stalled_bytes++;
        return;
    }
    memmove(g_out, g_out + n, g_out_n - (size_t)n);
    g_out_n -= (size_t)n;
}

static void on_signal(int sig) { (void)sig; g_stop = 1; }

static int usage(const char *why)
{
    fprintf(stderr, "teapluck-fw: %s (see docs/firmware.md)\n", why);
    return 2;
}

static int motor_index(const char *s)
{
    static const char *const names[3] = {"a_switch", "a_pull", "b_switch"};
    for (int i = 0; i < 3; i++)
        if (strcmp(s, names[i]) == 0)
            return i;
    return -1;
}

static int parse_double(const char *s, double *out)
{
    char *end;
    errno = 0;
    double v = strtod(s, &end);
    if (errno || end == s || *end || !isfinite(v))
        return -1;
    *out = v;
    return 0;
}

/* --script: a deterministic session on stdin/stdout, in device time. Lines in:
 *   rx <hex bytes>   deliver the bytes now     run <us>   advance device time to <us>
 * Lines out: tx <device us> <hex of one wire frame, delimiter included>. */
static int run_script(void)
{
    char line[4096];
    while (fgets(line, sizeof line, stdin)) {
        if (strncmp(line, "rx", 2) == 0) {
            char *p = line + 2;
            for (;;) {
                char *end;
                long v = strtol(p, &end, 16);
                if (end == p)
                    break;
                fw_isr_uart_rx(&g_fw, (uint8_t)(v & 0xFF));
                p = end;
            }
            fw_poll(&g_fw);
        } else if (strncmp(line, "run", 3) == 0) {
            advance_to(strtoull(line + 3, NULL, 10));
        } else if (line[0] != '\n' && line[0] != '#') {
            fprintf(stderr, "teapluck-fw: --script: bad line: %s", line);
            return 2;
        }
        drain_tx(-1, stdout);
    }
    return 0;
}

/* --physics-trace: world.c driven by given positions, for the test against physics.py.
 * First line: the stem's 9 fields (physics.Stem order); then lines "p0 p1 p2 dt"; each
 * answered "force_true tension crushed separated torn_tissue slip_mm". */
static int run_trace(void)
{
    stem_t s;
    if (scanf("%lf %lf %lf %lf %lf %lf %lf %lf %lf", &s.diameter_mm, &s.stiffness, &s.crush_force,
              &s.strength, &s.friction, &s.axial_stiffness, &s.tissue_strength, &s.margin_mm,
              &s.placement_error_mm) != 9)
        return usage("--physics-trace: the first line is the stem's 9 fields");
    world_load_stem(&g_world, &s);
    long p0, p1, p2;
    double dt;
    while (scanf("%ld %ld %ld %lf", &p0, &p1, &p2, &dt) == 4) {
        g_world.pos[0] = (int32_t)p0;
        g_world.pos[1] = (int32_t)p1;
        g_world.pos[2] = (int32_t)p2;
        world_advance(&g_world, dt);
        printf("%.17g %.17g %d %d %d %.17g\n", g_world.force_true, g_world.tension, g_world.st.crushed,
               g_world.st.separated, g_world.st.torn_tissue, g_world.st.slip_mm);
    }
    return 0;
}

int main(int argc, char **argv)
{
    world_params_t wp;
    stem_t fixed;
    int stem_mode = 0, script = 0, trace = 0;
    uint8_t protocol = FW_PROTOCOL;
    double watchdog_ms = FW_WATCHDOG_US / 1000.0;
    unsigned long long seed = 0;
    const char *link = NULL;
    world_defaults(&wp);
    stem_defaults(&fixed);
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        double d;
        if (strcmp(a, "--no-stem") == 0) { stem_mode = 2; continue; }
        if (strcmp(a, "--script") == 0) { script = 1; continue; }
        if (strcmp(a, "--physics-trace") == 0) { trace = 1; continue; }
        if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
            printf("usage: teapluck-fw [--seed N] [--link PATH] [--no-stem] [--stem-diameter MM] "
                   "[--noise COUNTS] [--drift COUNTS_PER_S] [--stuck-sensor-at S] "
                   "[--stall-motor a_switch|a_pull|b_switch] [--stall-at S] [--estop-at S] [--protocol 1|2] [--watchdog-ms MS] "
                   "[--script] [--physics-trace]\n"
                   "The finger's firmware on a pseudo-terminal: prints the pty's path, then "
                   "serves docs/protocol.md on it until SIGINT/SIGTERM.\n");
            return 0;
        }
        if (!v)
            return usage("an option is missing its value");
        i++;
        if (strcmp(a, "--seed") == 0) {
            char *end;
            seed = strtoull(v, &end, 10);
            if (*end || end == v)
                return usage("--seed: not a whole number");
        } else if (strcmp(a, "--protocol") == 0) {
            if (strcmp(v, "1") != 0 && strcmp(v, "2") != 0)
                return usage("--protocol: 1 or 2");
            protocol = (uint8_t)(v[0] - '0');
        } else if (strcmp(a, "--link") == 0) {
            link = v;
        } else if (strcmp(a, "--stall-motor") == 0) {
            if ((wp.stalled_motor = motor_index(v)) < 0)
                return usage("--stall-motor: one of a_switch, a_pull, b_switch");
        } else if (parse_double(v, &d) != 0) {
            fprintf(stderr, "teapluck-fw: %s: not a number: %s\n", a, v);
            return 2;
        } else if (strcmp(a, "--stem-diameter") == 0 && d > 0) {
            stem_mode = 1;
            fixed.diameter_mm = d;
        } else if (strcmp(a, "--noise") == 0 && d >= 0) {
            wp.noise_counts = d;
        } else if (strcmp(a, "--drift") == 0) {
            wp.drift_counts_per_s = d;
        } else if (strcmp(a, "--stuck-sensor-at") == 0 && d >= 0) {
            wp.stuck_sensor_at_s = d;
        } else if (strcmp(a, "--stall-at") == 0 && d >= 0) {
            wp.stall_at_s = d;
        } else if (strcmp(a, "--estop-at") == 0 && d >= 0) {
            wp.estop_at_s = d;
        } else if (strcmp(a, "--watchdog-ms") == 0 && d >= 1 && d <= 60000) {
            watchdog_ms = d;
        } else {
            fprintf(stderr, "teapluck-fw: unknown option or bad value: %s %s\n", a, v);
            return 2;
        }
    }
    world_init(&g_world, &wp, seed, stem_mode, &fixed);
    fw_init(&g_fw);
    g_fw.max_protocol = protocol;
    g_fw.watchdog_us = (uint32_t)(watchdog_ms * 1000.0);
    if (trace)
        return run_trace();
    if (script)
        return run_script();

    int master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || grantpt(master) != 0 || unlockpt(master) != 0) {
        perror("teapluck-fw: cannot open a pseudo-terminal");
        return 1;
    }
    const char *name = ptsname(master);
    int slave = name ? open(name, O_RDWR | O_NOCTTY) : -1; /* held open: no hang-up between hosts */
    if (slave < 0) {
        perror("teapluck-fw: cannot open the pty's slave");
        return 1;
    }
    struct termios tio;
    if (tcgetattr(slave, &tio) == 0) {
        cfmakeraw(&tio);
        tcsetattr(slave, TCSANOW, &tio);
    }
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    if (link) {
        unlink(link);
        if (symlink(name, link) != 0) {
            fprintf(stderr, "teapluck-fw: --link %s: %s\n", link, strerror(errno));
            return 2;
        }
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
    printf("%s\n", name);
    fflush(stdout);

    uint64_t t0 = mono_us(), last = t0;
    while (!g_stop) {
        uint64_t now = mono_us();
        if (now - last > 20000u) /* descheduled: a real MCU would have heard the host meanwhile */
            g_fw.last_rx_us += (uint32_t)(now - last - 20000u);
        last = now;
        uint8_t buf[4096];
        ssize_t n;
        while ((n = read(master, buf, sizeof buf)) > 0) {
            /* a pty delivers faster than any UART: the main loop polls between bytes as
             * the board's does between interrupts */
            for (ssize_t k = 0; k < n; k++) {
                fw_isr_uart_rx(&g_fw, buf[k]);
                if ((k & 63) == 63)
                    fw_poll(&g_fw);
            }
            fw_poll(&g_fw);
        }
        fw_poll(&g_fw);
        advance_to(now - t0);
        drain_tx(master, NULL);
        uint64_t wake = g_next_adc_us > g_dev_us ? g_next_adc_us - g_dev_us : 0;
        struct pollfd pfd = {.fd = master, .events = POLLIN};
        int ms = (int)(wake / 1000u);
        if (g_out_n)
            pfd.events |= POLLOUT;
        poll(&pfd, 1, ms > 2 ? 2 : ms);
    }
    if (link)
        unlink(link);
    fw_counters_t *c = &g_fw.c;
    printf("stopped: %u stems (%u plucked), watchdog trips %u, frames in %u, out %u, crc errors %u, "
           "malformed %u, overlong %u, bytes dropped %u, rx overflow %u, tx dropped %u, "
           "retransmits %u, steps lost %u\n",
           g_world.stems_done, g_world.successes, c->watchdog_trips, c->frames_in, c->frames_out,
           c->crc_errors, c->malformed, c->overlong, c->bytes_dropped, c->rx_overflow_bytes,
           c->tx_dropped_frames, c->retransmits, g_fw.mo.steps_lost);
    fflush(stdout);
    close(slave);
    close(master);
    return 0;
}
