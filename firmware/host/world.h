/* The finger and its stem for the host build: a C port of drivers/physics.py (clamp, pull,
 * stem, strain gauge) and of the emulator's stem policy. The motors' positions are the
 * steps the firmware's HAL pulses; this model only refuses the ones a real finger would
 * (hard stops, a stem pushing back at the stall force, an injected stall).
 * tests/firmware/test_world.py checks it against physics.py. */
#ifndef TEAPLUCK_WORLD_H
#define TEAPLUCK_WORLD_H
#include <stdbool.h>
#include <stdint.h>

typedef struct {
    double steps_per_mm, gap_open_mm, min_gap_mm, max_lift_mm, gripper_stiffness, stall_force;
    int adc_bits;
    double adc_offset, counts_per_newton, noise_counts, drift_counts_per_s;
    double nonlinearity_counts_per_n2, cross_sensitivity;
    double stuck_sensor_at_s;   /* < 0: never */
    int stalled_motor;          /* -1: none */
    double stall_at_s;
    double estop_at_s;          /* < 0: never (host build only) */
} world_params_t;

typedef struct {
    double diameter_mm, stiffness, crush_force, strength, friction, axial_stiffness;
    double tissue_strength, margin_mm, placement_error_mm;
} stem_t;

typedef struct {
    bool present, crushed, separated, torn_tissue;
    double slip_mm, peak_tension;
} stem_state_t;

typedef struct {
    world_params_t p;
    double t;
    int32_t pos[3];
    bool diag[3];
    bool has_stem;
    stem_t stem;
    stem_state_t st;
    double tension, force_true, lift_at_grip;
    bool have_lift_at_grip;
    bool stuck, was_closed;
    int stuck_raw;
    uint64_t rng[4];
    /* stem policy */
    int stem_mode;              /* 0 draw, 1 fixed, 2 none */
    stem_t fixed;
    uint32_t stems_done, successes;
} world_t;

void world_defaults(world_params_t *p);
void stem_defaults(stem_t *s);
void world_init(world_t *w, const world_params_t *p, uint64_t seed, int stem_mode, const stem_t *fixed);
void world_load_stem(world_t *w, const stem_t *s); /* NULL: nothing between the jaws */
bool world_step(world_t *w, int motor, int dir);   /* a step pulse; false if refused */
uint32_t world_inputs(const world_t *w);           /* HAL_IN_* bits */
void world_advance(world_t *w, double dt);         /* the stem, over dt seconds */
int world_read_raw(world_t *w);
void world_stem_policy(world_t *w);
void world_gaps_mm(const world_t *w, double *up, double *low);
const char *world_outcome(const world_t *w);

#endif
