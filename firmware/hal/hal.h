/* The hardware abstraction layer: everything the portable core needs from a board.
 *
 * The core (firmware/core) calls only these functions; a board port (stm32f405/) or the
 * host build (host/) implements them. Interrupt entry points go the other way: the board's
 * ISRs call fw_isr_step(), fw_isr_adc(), fw_isr_uart_rx() and fw_isr_uart_tx() (core/device.h).
 */
#ifndef TEAPLUCK_HAL_H
#define TEAPLUCK_HAL_H

#include <stdbool.h>
#include <stdint.h>

/* Digital inputs, read together (one GPIO port read on the board). Bits: */
#define HAL_IN_ESTOP        (1u << 0)  /* hardware e-stop pressed (NC loop open) */
#define HAL_IN_HOME(m)      (1u << (1 + (m)))  /* motor m at its home (zero) switch */
#define HAL_IN_MAX(m)       (1u << (4 + (m)))  /* motor m at its far hard stop */
#define HAL_IN_DIAG(m)      (1u << (7 + (m)))  /* driver m: the last step was lost (stall) */
#define HAL_IN_DRVFAULT(m)  (1u << (10 + (m))) /* driver m reports a fault (over-temp, short) */

/* A free-running microsecond clock, wrapping at 2^32. Callable from ISRs. */
uint32_t hal_micros(void);

/* The digital inputs above. Callable from ISRs; must take well under 1 us. */
uint32_t hal_inputs(void);

/* One step pulse on motor m (0 A-switch, 1 A-pull, 2 B-switch) in direction dir (+1/-1).
 * Called only from the step ISR. The driver's DIR setup time is the board's business. */
void hal_step(uint8_t m, int8_t dir);

/* Run (or stop) the step ISR, fw_isr_step() at FW_STEP_HZ. The core starts it with a
 * motion command and stops it when every motor stands, so an idle finger takes no step
 * interrupts. Callable from the step ISR itself. */
void hal_step_timer(bool on);

/* Stepper drivers' enable line (all three). */
void hal_drivers_enable(bool on);

/* Start the strain-gauge ADC at rate_hz conversions per second; each conversion ends in
 * fw_isr_adc(raw). Called with interrupts enabled, from the main loop. */
void hal_adc_rate(uint32_t rate_hz);

/* Bytes are waiting in the core's TX ring: start (or keep) the transmitter, which pulls
 * them with fw_isr_uart_tx(). */
void hal_uart_kick(void);

/* The status LED. */
void hal_led(bool on);

/* Critical sections around data shared with ISRs (nesting not needed). */
uint32_t hal_irq_save(void);
void hal_irq_restore(uint32_t state);

#endif
