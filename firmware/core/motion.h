/* Step/dir motion of the three steppers: trapezoidal moves, velocity runs, the geared
 * SYNC_PULL, homing on the zero switches, soft and hard limits, stall handling.
 *
 * Two contexts share this state: motion_isr() runs in the step timer ISR at FW_STEP_HZ
 * (a phase accumulator per motor emits the steps; every FW_STEP_HZ / FW_RAMP_HZ ticks it
 * also runs the acceleration ramps), and the main loop's commands, which change it inside
 * a critical section (hal_irq_save). */
#ifndef TEAPLUCK_MOTION_H
#define TEAPLUCK_MOTION_H
#include <stdbool.h>
#include <stdint.h>
#include "fw_config.h"

#define MOT_MOVING  0x01u /* STATUS flags, protocol section 5 */
#define MOT_STALLED 0x02u
#define MOT_LIMIT   0x04u

enum { MODE_IDLE, MODE_VEL, MODE_MOVE, MODE_FOLLOW, MODE_SEEK };

typedef struct {
    int32_t pos;       /* steps from home, counted by the ISR (only steps the driver took) */
    int32_t target;    /* MODE_MOVE: where to stop; MODE_SEEK: how far to look */
    float v;           /* current signed speed, steps/s (the ramp's state) */
    float target_v;    /* MODE_VEL */
    float speed;       /* MODE_MOVE cruise speed, MODE_SEEK speed */
    uint32_t inc;      /* phase increment per step tick: |v| / FW_STEP_HZ in Q0.32 */
    uint32_t phase;
    int8_t dir;
    uint8_t mode;
    uint8_t flags;     /* MOT_STALLED | MOT_LIMIT */
    uint8_t homing;    /* 1: this move to zero is a HOME; the switch is checked at the end */
    uint8_t hit;       /* set by the ISR: 1 a limit stopped a step, 2 the driver lost one */
} motor_t;

typedef struct {
    motor_t m[FW_NMOTORS];
    uint32_t ramp_div;
    bool running;          /* the step ISR is on */
    uint32_t steps_lost;   /* steps the drivers reported lost (DIAG) */
    uint32_t limit_hits;   /* steps refused at a limit */
    uint32_t home_misses;  /* homing that did not find the switch */
} motion_t;

void motion_init(motion_t *mo);

/* Step ISR body: at most 4 hal_step() and 5 hal_inputs() calls, plus the ramps of three
 * motors on every FW_STEP_HZ / FW_RAMP_HZ-th call. */
void motion_isr(motion_t *mo);

/* Commands (main loop): each runs in a critical section. Speeds are steps/s, checked by
 * the caller against FW_MAX_SPEED. */
void motion_move_to(motion_t *mo, uint8_t m, int32_t pos, float speed);
void motion_velocity(motion_t *mo, uint8_t mask, float speed);
void motion_sync_pull(motion_t *mo, int32_t steps, float speed);
void motion_stop(motion_t *mo, uint8_t mask);   /* ramped, hold position */
void motion_halt(motion_t *mo, uint8_t mask);   /* at once, no ramp */
void motion_estop(motion_t *mo);                /* halt all, then open both pairs */
void motion_home(motion_t *mo, float speed);

/* A consistent copy of one motor for STATUS (position, flags incl. MOT_MOVING). */
void motion_status(const motion_t *mo, int32_t pos[FW_NMOTORS], uint8_t flags[FW_NMOTORS]);

#endif
