/* Step generation and ramps (see motion.h). Ramps follow drivers/physics.py: the speed
 * moves towards its goal by at most FW_ACCEL x dt per ramp tick; a move's goal speed is
 * min(cruise, sqrt(2 a d)) towards the target, and the ISR emits no step past the target. */
#include "motion.h"
#include <math.h>
#include <string.h>
#include "../hal/hal.h"

#define RAMP_DT   (1.0f / (float)FW_RAMP_HZ)
#define INC_SCALE (4294967296.0f / (float)FW_STEP_HZ)

static int32_t soft_max(uint8_t m)
{
    return m == FW_A_PULL ? FW_MAX_LIFT_MM * FW_STEPS_PER_MM : FW_POS_MAX;
}

void motion_init(motion_t *mo)
{
    memset(mo, 0, sizeof *mo);
    for (int i = 0; i < FW_NMOTORS; i++)
        mo->m[i].dir = 1;
}

/* One step of motor i in direction d, unless a limit or the driver refuses it. ISR only. */
static bool try_step(motion_t *mo, uint8_t i, int8_t d, uint32_t in)
{
    motor_t *m = &mo->m[i];
    int32_t np = m->pos + d;
    int32_t lo = m->mode == MODE_SEEK ? m->target : 0;
    if ((d < 0 && ((in & HAL_IN_HOME(i)) || np < lo)) || (d > 0 && ((in & HAL_IN_MAX(i)) || np > soft_max(i)))) {
        m->hit = 1;
        mo->limit_hits++;
        return false;
    }
    hal_step(i, d);
    if (hal_inputs() & HAL_IN_DIAG(i)) {
        m->hit = 2;
        mo->steps_lost++;
        return false;
    }
    m->pos = np;
    m->flags &= (uint8_t)~(MOT_STALLED | MOT_LIMIT);
    return true;
}

static void set_speed(motor_t *m, float v)
{
    m->v = v;
    m->dir = v < 0 ? -1 : 1;
    float a = fabsf(v);
    m->inc = a > 0.0f ? (uint32_t)(a * INC_SCALE) : 0u;
}

static float clipf(float v, float lim) { return v > lim ? lim : (v < -lim ? -lim : v); }

static void ramp(motion_t *mo, uint32_t in)
{
    bool busy = false;
    for (uint8_t i = 0; i < FW_NMOTORS; i++) {
        motor_t *m = &mo->m[i];
        if (m->mode == MODE_FOLLOW) {
            motor_t *p = &mo->m[FW_A_PULL];
            if (m->hit)
                m->flags |= m->hit == 1 ? MOT_LIMIT : MOT_STALLED;
            m->hit = 0;
            m->v = p->v;
            if (p->mode != MODE_MOVE && p->mode != MODE_VEL) { /* A-pull's move is done */
                m->mode = MODE_IDLE;
                set_speed(m, 0.0f);
            } else if (p->mode == MODE_VEL && p->target_v == 0.0f && p->v == 0.0f) {
                m->mode = MODE_IDLE;
                set_speed(m, 0.0f);
            }
            continue;
        }
        if (m->hit == 1) { /* a hard or soft limit: stop there (protocol: "until ... a limit") */
            m->flags |= MOT_LIMIT;
            m->mode = MODE_IDLE;
            m->homing = 0;
            set_speed(m, 0.0f);
        } else if (m->hit == 2) { /* the driver lost a step: stand, try again from rest */
            m->flags |= MOT_STALLED;
            set_speed(m, 0.0f);
        }
        m->hit = 0;
        float want = 0.0f;
        if (m->mode == MODE_MOVE) {
            int32_t dist = m->target - m->pos;
            if (dist == 0) {
                set_speed(m, 0.0f);
                if (m->homing && !(in & HAL_IN_HOME(i))) { /* zero, but not the switch: look further */
                    m->mode = MODE_SEEK;
                    m->target = m->pos - FW_HOME_SEEK_STEPS;
                    m->speed = m->speed < FW_HOME_SEEK_SPEED ? m->speed : FW_HOME_SEEK_SPEED;
                } else {
                    m->mode = MODE_IDLE;
                    m->homing = 0;
                }
                continue;
            }
            float d = (float)(dist < 0 ? -dist : dist);
            float vs = sqrtf(2.0f * FW_ACCEL * d);
            want = (vs < m->speed ? vs : m->speed) * (dist < 0 ? -1.0f : 1.0f);
        } else if (m->mode == MODE_VEL) {
            want = m->target_v;
            if (want == 0.0f && m->v == 0.0f)
                m->mode = MODE_IDLE;
        } else if (m->mode == MODE_SEEK) {
            if (in & HAL_IN_HOME(i)) { /* found the switch: this is zero */
                m->pos = 0;
                m->mode = MODE_IDLE;
                m->homing = 0;
                set_speed(m, 0.0f);
                continue;
            }
            if (m->pos <= m->target) {
                mo->home_misses++;
                m->mode = MODE_IDLE;
                m->homing = 0;
                m->flags |= MOT_LIMIT;
                set_speed(m, 0.0f);
                continue;
            }
            want = -m->speed;
        }
        set_speed(m, m->v + clipf(want - m->v, FW_ACCEL * RAMP_DT));
    }
    for (uint8_t i = 0; i < FW_NMOTORS; i++)
        busy = busy || mo->m[i].mode != MODE_IDLE || mo->m[i].v != 0.0f;
    if (!busy) { /* every motor stands: no step interrupts until the next command */
        mo->running = false;
        hal_step_timer(false);
    }
}

/* A command changed a motor: make sure the step ISR runs. In a critical section. */
static void run(motion_t *mo)
{
    if (!mo->running) {
        mo->running = true;
        mo->ramp_div = 0;
        hal_step_timer(true);
    }
}

void motion_isr(motion_t *mo)
{
    uint32_t in = hal_inputs();
    for (uint8_t i = 0; i < FW_NMOTORS; i++) {
        motor_t *m = &mo->m[i];
        if (m->mode == MODE_FOLLOW || m->inc == 0)
            continue;
        uint32_t before = m->phase;
        m->phase += m->inc;
        if (m->phase >= before)
            continue; /* no whole step yet */
        if (m->mode == MODE_MOVE && m->pos == m->target)
            continue; /* arrived: the ramp tick ends the move */
        int8_t d = m->dir;
        if (try_step(mo, i, d, in) && i == FW_A_PULL && mo->m[FW_A_SWITCH].mode == MODE_FOLLOW)
            (void)try_step(mo, FW_A_SWITCH, d, in);
    }
    if (++mo->ramp_div >= FW_STEP_HZ / FW_RAMP_HZ) {
        mo->ramp_div = 0;
        ramp(mo, in);
    }
}

static void start(motor_t *m)
{
    m->flags = 0;
    m->hit = 0;
    m->homing = 0;
}

void motion_move_to(motion_t *mo, uint8_t i, int32_t pos, float speed)
{
    uint32_t s = hal_irq_save();
    motor_t *m = &mo->m[i];
    if (m->mode == MODE_FOLLOW)
        m->v = mo->m[FW_A_PULL].v;
    start(m);
    m->mode = MODE_MOVE;
    m->target = pos;
    m->speed = fminf(fabsf(speed), FW_MAX_SPEED);
    set_speed(m, m->v);
    run(mo);
    hal_irq_restore(s);
}

void motion_velocity(motion_t *mo, uint8_t mask, float speed)
{
    uint32_t s = hal_irq_save();
    for (uint8_t i = 0; i < FW_NMOTORS; i++) {
        if (!(mask >> i & 1u))
            continue;
        motor_t *m = &mo->m[i];
        if (m->mode == MODE_FOLLOW)
            set_speed(m, mo->m[FW_A_PULL].v);
        start(m);
        m->mode = MODE_VEL;
        m->target_v = clipf(speed, FW_MAX_SPEED);
    }
    run(mo);
    hal_irq_restore(s);
}

void motion_sync_pull(motion_t *mo, int32_t steps, float speed)
{
    uint32_t s = hal_irq_save();
    motor_t *sw = &mo->m[FW_A_SWITCH], *p = &mo->m[FW_A_PULL];
    start(sw);
    sw->mode = MODE_FOLLOW;
    set_speed(sw, 0.0f);
    sw->phase = 0;
    int64_t t = (int64_t)p->pos + steps;
    int32_t hi = soft_max(FW_A_PULL);
    start(p);
    p->mode = MODE_MOVE;
    p->target = (int32_t)(t < 0 ? 0 : (t > hi ? hi : t));
    p->speed = fminf(fabsf(speed), FW_MAX_SPEED);
    run(mo);
    hal_irq_restore(s);
}

void motion_stop(motion_t *mo, uint8_t mask)
{
    uint32_t s = hal_irq_save();
    for (uint8_t i = 0; i < FW_NMOTORS; i++) {
        if (!(mask >> i & 1u))
            continue;
        motor_t *m = &mo->m[i];
        if (m->mode == MODE_FOLLOW) {
            if (mask & (1u << FW_A_PULL))
                continue; /* stays geared while A-pull ramps down: the grip holds */
            set_speed(m, mo->m[FW_A_PULL].v);
        }
        m->homing = 0;
        m->mode = MODE_VEL;
        m->target_v = 0.0f;
    }
    run(mo);
    hal_irq_restore(s);
}

void motion_halt(motion_t *mo, uint8_t mask)
{
    uint32_t s = hal_irq_save();
    for (uint8_t i = 0; i < FW_NMOTORS; i++) {
        if (!(mask >> i & 1u))
            continue;
        motor_t *m = &mo->m[i];
        m->mode = MODE_IDLE;
        m->homing = 0;
        m->target_v = 0.0f;
        set_speed(m, 0.0f);
    }
    if (mask & (1u << FW_A_PULL) && mo->m[FW_A_SWITCH].mode == MODE_FOLLOW) {
        mo->m[FW_A_SWITCH].mode = MODE_IDLE;
        set_speed(&mo->m[FW_A_SWITCH], 0.0f);
    }
    hal_irq_restore(s);
}

void motion_estop(motion_t *mo)
{
    motion_halt(mo, 0x7u);
    motion_move_to(mo, FW_A_SWITCH, mo->m[FW_A_PULL].pos, FW_MAX_SPEED);
    motion_move_to(mo, FW_B_SWITCH, 0, FW_MAX_SPEED);
}

void motion_home(motion_t *mo, float speed)
{
    for (uint8_t i = 0; i < FW_NMOTORS; i++) {
        motion_move_to(mo, i, 0, speed);
        uint32_t s = hal_irq_save();
        mo->m[i].homing = 1;
        hal_irq_restore(s);
    }
}

void motion_status(const motion_t *mo, int32_t pos[FW_NMOTORS], uint8_t flags[FW_NMOTORS])
{
    uint32_t s = hal_irq_save();
    for (int i = 0; i < FW_NMOTORS; i++) {
        const motor_t *m = &mo->m[i];
        bool moving = m->v != 0.0f || (m->mode == MODE_VEL && m->target_v != 0.0f) || m->mode == MODE_SEEK;
        pos[i] = m->pos;
        flags[i] = (uint8_t)((m->flags & (MOT_STALLED | MOT_LIMIT)) | (moving ? MOT_MOVING : 0u));
    }
    hal_irq_restore(s);
}
