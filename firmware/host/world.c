/* See world.h. The formulas are physics.py's, line by line; the random draws use
 * xoshiro256** instead of numpy (so a seed gives the same kind of stems, not the same ones). */
#include "world.h"
#include <math.h>
#include <string.h>
#include "../hal/hal.h"

#define A_SWITCH 0
#define A_PULL 1
#define B_SWITCH 2

static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t next_u64(world_t *w)
{
    uint64_t *s = w->rng;
    uint64_t r = rotl(s[1] * 5u, 7) * 9u, t = s[1] << 17;
    s[2] ^= s[0]; s[3] ^= s[1]; s[1] ^= s[2]; s[0] ^= s[3]; s[2] ^= t; s[3] = rotl(s[3], 45);
    return r;
}

static double uniform(world_t *w, double lo, double hi)
{
    return lo + (hi - lo) * ((double)(next_u64(w) >> 11) * (1.0 / 9007199254740992.0));
}

static double normal(world_t *w)
{
    for (;;) { /* Marsaglia's polar method */
        double u = uniform(w, -1.0, 1.0), v = uniform(w, -1.0, 1.0), s = u * u + v * v;
        if (s < 1.0 && s > 0.0)
            return u * sqrt(-2.0 * log(s) / s);
    }
}

void world_defaults(world_params_t *p)
{
    *p = (world_params_t){
        .steps_per_mm = 200.0, .gap_open_mm = 6.0, .min_gap_mm = 0.0, .max_lift_mm = 25.0,
        .gripper_stiffness = 4.0 / 0.027, .stall_force = 15.0, .adc_bits = 12,
        .adc_offset = 512.0, .counts_per_newton = 200.0, .noise_counts = 2.0,
        .drift_counts_per_s = 0.0, .nonlinearity_counts_per_n2 = 0.0, .cross_sensitivity = 0.35,
        .stuck_sensor_at_s = -1.0, .stalled_motor = -1, .stall_at_s = 0.0, .estop_at_s = -1.0};
}

void stem_defaults(stem_t *s)
{
    *s = (stem_t){.diameter_mm = 1.5, .stiffness = 25.0, .crush_force = 7.5, .strength = 2.4,
                  .friction = 0.55, .axial_stiffness = 2.0, .tissue_strength = 0.9,
                  .margin_mm = 2.0, .placement_error_mm = 0.0};
}

/* StemDistribution().draw() */
static void draw_stem(world_t *w, stem_t *s)
{
    stem_defaults(s);
    double d = uniform(w, 0.8, 2.5);
    s->diameter_mm = d;
    s->stiffness = uniform(w, 18.0, 32.0);
    s->crush_force = uniform(w, 5.0, 7.0) + 1.5 * d;
    s->strength = uniform(w, 1.2, 1.8) * d + 0.4;
    s->friction = uniform(w, 0.45, 0.7);
    s->placement_error_mm = normal(w) * 0.7;
}

void world_load_stem(world_t *w, const stem_t *s)
{
    w->has_stem = s != NULL;
    if (s)
        w->stem = *s;
    memset(&w->st, 0, sizeof w->st);
    w->st.present = s != NULL;
    w->tension = 0.0;
    w->have_lift_at_grip = false;
}

static void next_stem(world_t *w)
{
    stem_t s;
    if (w->stem_mode == 2) {
        world_load_stem(w, NULL);
    } else if (w->stem_mode == 1) {
        world_load_stem(w, &w->fixed);
    } else {
        draw_stem(w, &s);
        world_load_stem(w, &s);
    }
}

void world_init(world_t *w, const world_params_t *p, uint64_t seed, int stem_mode, const stem_t *fixed)
{
    memset(w, 0, sizeof *w);
    w->p = *p;
    uint64_t z = seed;
    for (int i = 0; i < 4; i++) { /* splitmix64 */
        z += 0x9E3779B97F4A7C15ull;
        uint64_t x = z;
        x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
        x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
        w->rng[i] = x ^ (x >> 31);
    }
    w->stem_mode = stem_mode;
    if (fixed)
        w->fixed = *fixed;
    next_stem(w);
}

void world_gaps_mm(const world_t *w, double *up, double *low)
{
    double spm = w->p.steps_per_mm;
    *up = w->p.gap_open_mm - (double)(w->pos[A_SWITCH] - w->pos[A_PULL]) / spm;
    *low = w->p.gap_open_mm - (double)w->pos[B_SWITCH] / spm;
}

static double hard_max(const world_t *w, int i)
{
    double closed = (w->p.gap_open_mm - w->p.min_gap_mm) * w->p.steps_per_mm;
    if (i == A_SWITCH)
        return (double)w->pos[A_PULL] + closed;
    if (i == B_SWITCH)
        return closed;
    return w->p.max_lift_mm * w->p.steps_per_mm;
}

static double clamp_force(const world_t *w, double gap)
{
    if (!w->has_stem || !w->st.present)
        return 0.0;
    double d = w->stem.diameter_mm * (w->st.crushed ? 0.35 : 1.0);
    if (gap >= d)
        return 0.0;
    double k = 1.0 / (1.0 / w->p.gripper_stiffness + 1.0 / w->stem.stiffness);
    return k * (d - gap);
}

bool world_step(world_t *w, int i, int dir)
{
    const world_params_t *p = &w->p;
    if (p->stalled_motor == i && w->t >= p->stall_at_s) {
        w->diag[i] = true;
        return false;
    }
    double np = (double)w->pos[i] + dir;
    if (np < 0.0 || np > hard_max(w, i))
        return false; /* the firmware saw the switch; a pulse past it moves nothing */
    if ((i == A_SWITCH || i == B_SWITCH) && dir > 0) {
        double up, low;
        world_gaps_mm(w, &up, &low);
        if (clamp_force(w, i == A_SWITCH ? up : low) >= p->stall_force) {
            w->diag[i] = true;
            return false;
        }
    }
    w->diag[i] = false;
    w->pos[i] += dir;
    return true;
}

uint32_t world_inputs(const world_t *w)
{
    uint32_t in = 0;
    for (int i = 0; i < 3; i++) {
        if (w->pos[i] <= 0)
            in |= HAL_IN_HOME(i);
        if ((double)w->pos[i] >= hard_max(w, i))
            in |= HAL_IN_MAX(i);
        if (w->diag[i])
            in |= HAL_IN_DIAG(i);
    }
    if (w->p.estop_at_s >= 0.0 && w->t >= w->p.estop_at_s)
        in |= HAL_IN_ESTOP;
    return in;
}

/* physics.py _step_stem() */
void world_advance(world_t *w, double dt)
{
    stem_state_t *st = &w->st;
    const stem_t *s = &w->stem;
    double up, low;
    w->t += dt;
    world_gaps_mm(w, &up, &low);
    double f_up = clamp_force(w, up), f_low = clamp_force(w, low);
    if (w->has_stem && st->present && !st->crushed && fmax(f_up, f_low) > s->crush_force) {
        st->crushed = true;
        f_up = clamp_force(w, up);
        f_low = clamp_force(w, low);
    }
    w->tension = 0.0;
    double lift = (double)w->pos[A_PULL] / w->p.steps_per_mm;
    bool gripped = w->has_stem && f_up > 0.05 && f_low > 0.05;
    if (gripped && !st->separated) {
        if (!w->have_lift_at_grip) {
            w->lift_at_grip = lift;
            w->have_lift_at_grip = true;
        }
        double stretch = lift - w->lift_at_grip - st->slip_mm;
        double t = fmax(0.0, s->axial_stiffness * stretch);
        double hold = 2.0 * s->friction * fmin(f_up, f_low);
        if (t > hold) {
            t = 0.8 * hold;
            st->slip_mm = lift - w->lift_at_grip - t / s->axial_stiffness;
        }
        double limit = fabs(s->placement_error_mm) > s->margin_mm ? s->tissue_strength : s->strength;
        if (st->crushed)
            limit *= 0.5;
        if (t > limit) {
            st->separated = true;
            st->torn_tissue = fabs(s->placement_error_mm) > s->margin_mm;
            t = 0.0;
        }
        w->tension = t;
        st->peak_tension = fmax(st->peak_tension, t);
    } else if (!gripped) {
        if (lift < 1e-6)
            w->have_lift_at_grip = false;
    }
    w->force_true = f_up + w->p.cross_sensitivity * w->tension;
}

static double raw_mean(const world_t *w)
{
    const world_params_t *p = &w->p;
    double v = p->adc_offset + p->drift_counts_per_s * w->t + p->counts_per_newton * w->force_true;
    if (p->nonlinearity_counts_per_n2 != 0.0)
        v += p->nonlinearity_counts_per_n2 * w->force_true * w->force_true;
    return v;
}

int world_read_raw(world_t *w)
{
    const world_params_t *p = &w->p;
    if (p->stuck_sensor_at_s >= 0.0 && w->t >= p->stuck_sensor_at_s) {
        if (!w->stuck) {
            w->stuck = true;
            w->stuck_raw = (int)nearbyint(raw_mean(w));
        }
        return w->stuck_raw;
    }
    double v = raw_mean(w) + (p->noise_counts > 0.0 ? normal(w) * p->noise_counts : 0.0);
    double r = nearbyint(v);
    double top = (double)((1 << p->adc_bits) - 1);
    return (int)(r < 0.0 ? 0.0 : (r > top ? top : r));
}

const char *world_outcome(const world_t *w)
{
    const stem_state_t *st = &w->st;
    if (!st->present)
        return "no_stem";
    if (st->crushed)
        return "clamp_broken";
    if (st->torn_tissue)
        return "incomplete";
    if (st->separated)
        return "success";
    if (st->slip_mm > 1.0)
        return "slipping";
    return "not_plucked";
}

/* the emulator's _stem_policy(): a fresh stem each time both pairs open after closing */
void world_stem_policy(world_t *w)
{
    double up, low, open = w->p.gap_open_mm;
    world_gaps_mm(w, &up, &low);
    if (fmin(up, low) < open - 0.5) {
        w->was_closed = true;
    } else if (w->was_closed && up >= open - 0.01 && low >= open - 0.01) {
        w->was_closed = false;
        if (w->has_stem) {
            w->stems_done++;
            if (strcmp(world_outcome(w), "success") == 0)
                w->successes++;
        }
        next_stem(w);
    }
}
