/* The finger's constants: protocol limits and the mechanism (drivers/physics.py's
 * FingerParams defaults, which describe the paper's finger). */
#ifndef TEAPLUCK_FW_CONFIG_H
#define TEAPLUCK_FW_CONFIG_H

#define FW_NAME            "teapluck-fw"
#define FW_PROTOCOL        2         /* the highest protocol version spoken */
#define FW_MINOR           0         /* firmware version: FW_PROTOCOL.FW_MINOR.FW_PATCH */
#define FW_PATCH           0
#define FW_GUARD_MAX_SPEED 2000.0    /* steps/s: a guarded close stops dead from this */
#define FW_DEFAULT_LIMIT_N 10.0      /* force limit of a version 2 session until SET_FORCE_LIMIT */

#define FW_MAX_RATE_HZ     2000u     /* FORCE rate limit (SET_RATE) */
#define FW_MIN_RATE_HZ     10u
#define FW_MAX_STATUS_HZ   200u
#define FW_ADC_BITS        12u       /* STM32F405 ADC1 behind an INA826 bridge amplifier */
#define FW_MAX_SPEED       6000.0f   /* steps/s: 30 mm/s at 200 steps/mm */
#define FW_ACCEL           60000.0f  /* steps/s^2 */
#define FW_STEPS_PER_MM    200
#define FW_GAP_OPEN_MM     6
#define FW_MAX_LIFT_MM     25
/* MOVE_TO positions 0..(gap_open + max_lift) x steps/mm (protocol section 6) */
#define FW_POS_MAX         ((FW_GAP_OPEN_MM + FW_MAX_LIFT_MM) * FW_STEPS_PER_MM)
#define FW_WATCHDOG_US     250000u
#define FW_STEP_HZ         40000u    /* step ISR rate: 6.7 ticks per step at full speed */
#define FW_RAMP_HZ         1000u     /* acceleration ramps, run from the step ISR */
#define FW_HOME_SEEK_STEPS 400       /* homing looks this far past zero for the switch */
#define FW_HOME_SEEK_SPEED 400.0f
#define FW_TARE_SAMPLES    16u       /* TARE averages the last samples */
#define FW_ADC_SAT_SAMPLES 20u       /* this many samples at a rail in a row: adc_saturated */

#define FW_NMOTORS         3
#define FW_A_SWITCH        0
#define FW_A_PULL          1
#define FW_B_SWITCH        2

/* Buffers (every one bounded; overflows are counted, never written past) */
#define FW_RX_RING         1024u     /* bytes from the UART ISR, power of two */
#define FW_TX_RING         4096u     /* encoded frames to the UART ISR, power of two */
#define FW_ADC_RING        16u       /* samples from the ADC ISR, power of two */
#define FW_MAX_BODY        254u      /* decoded frame: header + payload + crc */
#define FW_MAX_COBS        255u      /* its COBS form, delimiter not counted */

#endif
