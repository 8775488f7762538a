"""The physical model of the finger and the stem it plucks.

One module, shared by the in-process simulated finger (:mod:`.sim`) and the
firmware emulator, so both fail the way the real finger does:

* **Kinematics.** Three steppers (A-switch, A-pull, B-switch) with steps/mm,
  maximum speed and acceleration (trapezoidal profile). The upper pair's gap is
  set by A-switch *relative to* A-pull (the inner sleeve against the mandrel),
  its height by A-pull; the lower pair's gap by B-switch. Moving A-switch and
  A-pull at the same angular velocity lifts the upper pair without changing its
  grip (paper, 2.2.1).
* **Clamp.** Jaws and stem in series: the gripper's stiffness follows the
  paper's finite-element result (0.027 mm deflection at the clamping point
  under 4 N, i.e. ~148 N/mm) and the green stem's transverse compliance. Force
  = k_eff x (d - gap) once the gap is below the stem diameter d. Above the
  stem's crush force the stem is crushed (Table 5 "clips broken").
* **Pull.** The stem between the pairs takes tension k_axial x lift. Each pair
  holds at most 2 mu F (two jaws, Coulomb friction); above that it slides
  (kinetic friction, "slipping"). Above the stem's tensile strength it
  separates between the pairs (success). If the upper pair was placed on the
  leaf tissue above the stem (a placement error larger than the stem's margin)
  the tissue tears first, at a lower tension ("incomplete").
* **Strain gauge.** Bridge -> amplifier -> 12-bit ADC: gain (counts/N), offset,
  white noise, quantisation, offset drift; the gauge also sees part of the pull
  tension (cross-sensitivity), which is what makes separation visible as a
  drop in the force signal.

Everything random is drawn from a ``numpy.random.Generator`` passed in, so a
seed fixes a trial exactly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from teapluck.vocab.events import MOTORS, MotorState

A_SWITCH, A_PULL, B_SWITCH = range(3)


@dataclass(frozen=True)
class FingerParams:
    """Mechanical and electrical constants of one finger."""

    steps_per_mm: float = 200.0  # 1.8 deg motor, 8 microsteps, 8 mm lead
    max_speed: float = 6000.0  # steps/s (30 mm/s)
    accel: float = 60000.0  # steps/s^2
    gap_open_mm: float = 6.0  # jaw gap at home
    min_gap_mm: float = 0.0  # jaws touch
    max_lift_mm: float = 25.0
    gripper_stiffness: float = 4.0 / 0.027  # N/mm, paper's FEA: 0.027 mm at 4 N
    stall_force: float = 15.0  # N the switch motors can push against
    # strain-gauge chain
    adc_bits: int = 12
    adc_offset: float = 512.0  # counts at zero force (bridge + amp offset)
    counts_per_newton: float = 200.0
    noise_counts: float = 2.0  # 1 sigma white noise (0.01 N)
    drift_counts_per_s: float = 0.0
    # bridge/amplifier nonlinearity, counts per N^2 (0: linear; for calibration tests)
    nonlinearity_counts_per_n2: float = 0.0
    cross_sensitivity: float = 0.35  # fraction of pull tension seen by the gauge
    # fault injection
    stuck_sensor_at_s: float | None = None
    stalled_motor: str | None = None
    stall_at_s: float = 0.0


@dataclass(frozen=True)
class Stem:
    """One tea shoot's stem, as the finger meets it."""

    diameter_mm: float = 1.5
    stiffness: float = 25.0  # N/mm transverse (stem compliance)
    crush_force: float = 7.5  # N per pair before the stem is crushed
    strength: float = 2.4  # N tensile strength between the pairs
    friction: float = 0.55  # static coefficient, jaw on stem
    axial_stiffness: float = 2.0  # N/mm
    tissue_strength: float = 0.9  # N: leaf tissue above the stem
    margin_mm: float = 2.0  # how far off the upper pair may sit and still hold stem
    placement_error_mm: float = 0.0

    @property
    def on_tissue(self) -> bool:
        return abs(self.placement_error_mm) > self.margin_mm


@dataclass(frozen=True)
class StemDistribution:
    """Where stems come from: ranges of the uniform draws (diameters 0.8-2.5 mm)."""

    diameter_mm: tuple[float, float] = (0.8, 2.5)
    stiffness: tuple[float, float] = (18.0, 32.0)
    friction: tuple[float, float] = (0.45, 0.7)
    strength_per_mm: tuple[float, float] = (1.2, 1.8)  # N per mm of diameter
    crush_base: tuple[float, float] = (5.0, 7.0)  # N, plus 1.5 N per mm
    placement_sigma_mm: float = 0.7

    def draw(self, rng: np.random.Generator) -> Stem:
        d = float(rng.uniform(*self.diameter_mm))
        return Stem(
            diameter_mm=d,
            stiffness=float(rng.uniform(*self.stiffness)),
            crush_force=float(rng.uniform(*self.crush_base) + 1.5 * d),
            strength=float(rng.uniform(*self.strength_per_mm) * d + 0.4),
            friction=float(rng.uniform(*self.friction)),
            placement_error_mm=float(rng.normal(0.0, self.placement_sigma_mm)),
        )


@dataclass
class _Motor:
    pos: float = 0.0
    vel: float = 0.0
    mode: str = "idle"  # idle | velocity | move
    target_vel: float = 0.0
    target_pos: float = 0.0
    speed: float = 0.0
    stalled: bool = False
    limit: bool = False


@dataclass
class StemState:
    """What happened to the stem so far: the ground truth of an attempt."""

    present: bool = True
    crushed: bool = False
    separated: bool = False
    torn_tissue: bool = False
    slip_mm: float = 0.0
    peak_tension: float = 0.0

    @property
    def outcome(self) -> str:
        """Table 5's categories, as the world knows them (not as the host sees)."""
        if not self.present:
            return "no_stem"
        if self.crushed:
            return "clamp_broken"
        if self.torn_tissue:
            return "incomplete"
        if self.separated:
            return "success"
        if self.slip_mm > 1.0:
            return "slipping"
        return "not_plucked"


class FingerPhysics:
    """Integrates motors, clamp, pull and sensor at a fixed step.

    Not thread-safe: the owner (simulated finger or emulator) steps it on one
    thread. Times are seconds of device time.
    """

    def __init__(self, params: FingerParams, rng: np.random.Generator,
                 stem: Stem | None = None) -> None:
        self.p = params
        self.rng = rng
        self.t = 0.0
        self.motors = [_Motor() for _ in MOTORS]
        self.stem: Stem | None = None
        self.state = StemState(present=False)
        self.tension = 0.0
        self._lift_at_grip: float | None = None
        self._stuck_raw: int | None = None
        self.tare_counts = params.adc_offset
        self.cal_gain = params.counts_per_newton  # device calibration (SET_CALIBRATION)
        self.force_true = 0.0
        # a reference weight hung on the gauge (rig calibration), newtons; 0 in every run
        self.external_force_n = 0.0
        if stem is not None:
            self.load_stem(stem)

    # -- the world -------------------------------------------------------
    def load_stem(self, stem: Stem | None) -> None:
        """Place a new stem between the jaws (None: nothing there)."""
        self.stem = stem
        self.state = StemState(present=stem is not None)
        self.tension = 0.0
        self._lift_at_grip = None

    def gaps_mm(self) -> tuple[float, float]:
        spm = self.p.steps_per_mm
        m = self.motors
        upper = self.p.gap_open_mm - (m[A_SWITCH].pos - m[A_PULL].pos) / spm
        lower = self.p.gap_open_mm - m[B_SWITCH].pos / spm
        return upper, lower

    def lift_mm(self) -> float:
        return self.motors[A_PULL].pos / self.p.steps_per_mm

    # -- commands --------------------------------------------------------
    def set_velocity(self, motor: int, speed: float) -> None:
        m = self.motors[motor]
        m.mode, m.target_vel = "velocity", _clip(speed, self.p.max_speed)

    def move_to(self, motor: int, position: float, speed: float) -> None:
        m = self.motors[motor]
        m.mode, m.target_pos, m.speed = "move", float(position), min(abs(speed), self.p.max_speed)

    def sync_pull(self, steps: float, speed: float) -> None:
        """A-switch and A-pull by the same steps at the same angular velocity.

        The firmware gears A-switch to A-pull (A-switch follows A-pull at the
        offset it has when the command arrives), so the upper pair's grip
        cannot change however the profile runs.
        """
        sw, pull = self.motors[A_SWITCH], self.motors[A_PULL]
        sw.mode, sw.vel, sw.target_pos = "follow", 0.0, sw.pos - pull.pos
        self.move_to(A_PULL, pull.pos + steps, speed)

    def stop(self, motors: tuple[int, ...] = (0, 1, 2)) -> None:
        """Ramped stop. During SYNC_PULL a stop that names A-pull leaves
        A-switch geared to it until A-pull stands (the grip holds); a stop of
        A-switch alone ends the gearing and ramps it down from A-pull's speed."""
        for i in motors:
            m = self.motors[i]
            if m.mode == "follow":
                if A_PULL in motors:
                    continue
                m.vel = self.motors[A_PULL].vel
            m.mode, m.target_vel = "velocity", 0.0

    def halt(self, motors: tuple[int, ...] = (0, 1, 2)) -> None:
        """Stop the named motors dead (no ramp) and hold: the guarded close's
        stop, from a speed a stepper stops at without losing steps."""
        for i in motors:
            m = self.motors[i]
            m.vel, m.mode, m.target_vel = 0.0, "velocity", 0.0

    def estop(self) -> None:
        """Immediate stop (no ramp), then open both pairs."""
        for m in self.motors:
            m.vel, m.mode, m.target_vel = 0.0, "velocity", 0.0
        self.open_all(self.p.max_speed)

    def open_all(self, speed: float) -> None:
        """Open both pairs where they stand (A-switch back to A-pull's level)."""
        self.move_to(A_SWITCH, self.motors[A_PULL].pos, speed)
        self.move_to(B_SWITCH, 0.0, speed)

    def home(self, speed: float) -> None:
        for i in range(3):
            self.move_to(i, 0.0, speed)

    def tare(self) -> None:
        self.tare_counts = float(self._raw_mean())

    def set_calibration(self, counts_per_newton: float, zero_counts: float) -> None:
        """The device's raw -> newtons conversion, as the host calibrated it."""
        self.cal_gain, self.tare_counts = float(counts_per_newton), float(zero_counts)

    # -- integration -----------------------------------------------------
    def step(self, dt: float) -> None:
        self.t += dt
        for i, m in enumerate(self.motors):
            if m.mode != "follow":
                self._step_motor(i, m, dt)
        sw, pull = self.motors[A_SWITCH], self.motors[A_PULL]
        if sw.mode == "follow":
            if pull.stalled or self.p.stalled_motor == MOTORS[A_SWITCH] and self.t >= self.p.stall_at_s:
                sw.stalled = True
            else:
                sw.pos, sw.vel = pull.pos + sw.target_pos, pull.vel
            if pull.mode != "move" and not (pull.mode == "velocity" and (pull.target_vel or pull.vel)):
                sw.mode, sw.target_vel, sw.vel = "velocity", 0.0, 0.0  # A-pull stands: the gearing ends
        self._step_stem()

    def _step_motor(self, i: int, m: _Motor, dt: float) -> None:
        p = self.p
        if p.stalled_motor == MOTORS[i] and self.t >= p.stall_at_s:
            m.stalled, m.vel = True, 0.0
            return
        if m.mode == "move":
            dist = m.target_pos - m.pos
            v_stop = math.sqrt(2.0 * p.accel * abs(dist))
            want = math.copysign(min(m.speed, v_stop), dist) if abs(dist) > 1e-9 else 0.0
        else:
            want = m.target_vel
        dv = _clip(want - m.vel, p.accel * dt)
        m.vel += dv
        new = m.pos + m.vel * dt
        if m.mode == "move" and (m.target_pos - m.pos) * (m.target_pos - new) <= 0:
            new, m.vel, m.mode, m.target_vel = m.target_pos, 0.0, "velocity", 0.0
        # hard limits: switch motors cannot close past touching jaws, nothing below home
        # a motor that reaches one stops there, as if stopped dead ("until ... a limit"),
        # and keeps the flag until it moves again
        lo, hi = 0.0, self._hard_max(i)
        if new < lo or new > hi:
            new, m.vel, m.limit = min(max(new, lo), hi), 0.0, True
            m.mode, m.target_vel = "velocity", 0.0
        elif new != m.pos:
            m.limit = False
        # a switch motor pushing a clamped stem stalls at its force limit
        if i in (A_SWITCH, B_SWITCH) and m.vel > 0 and self._pair_force(i) >= p.stall_force:
            new, m.vel, m.stalled = m.pos, 0.0, True
        elif m.vel != 0:
            m.stalled = False
        m.pos = new

    def _hard_max(self, i: int) -> float:
        spm = self.p.steps_per_mm
        closed = (self.p.gap_open_mm - self.p.min_gap_mm) * spm
        if i == A_SWITCH:
            return self.motors[A_PULL].pos + closed
        if i == B_SWITCH:
            return closed
        return self.p.max_lift_mm * spm

    def _pair_force(self, i: int) -> float:
        up, low = self.gaps_mm()
        return self._clamp_force(up if i == A_SWITCH else low)

    def _clamp_force(self, gap: float) -> float:
        s = self.stem
        if s is None or not self.state.present:
            return 0.0
        d = s.diameter_mm * (0.35 if self.state.crushed else 1.0)
        if gap >= d:
            return 0.0
        k = 1.0 / (1.0 / self.p.gripper_stiffness + 1.0 / s.stiffness)
        return k * (d - gap)

    def _step_stem(self) -> None:
        st, s = self.state, self.stem
        up, low = self.gaps_mm()
        f_up, f_low = self._clamp_force(up), self._clamp_force(low)
        if s is not None and st.present and not st.crushed and max(f_up, f_low) > s.crush_force:
            st.crushed = True
            f_up, f_low = self._clamp_force(up), self._clamp_force(low)
        self.tension = 0.0
        lift = self.lift_mm()
        gripped = s is not None and f_up > 0.05 and f_low > 0.05
        if gripped and not st.separated:
            if self._lift_at_grip is None:
                self._lift_at_grip = lift
            stretch = lift - self._lift_at_grip - st.slip_mm
            t = max(0.0, s.axial_stiffness * stretch)
            hold = 2.0 * s.friction * min(f_up, f_low)
            if t > hold:  # slide: kinetic friction carries the load
                t = 0.8 * hold
                st.slip_mm = lift - self._lift_at_grip - t / s.axial_stiffness
            limit = s.tissue_strength if s.on_tissue else s.strength
            if st.crushed:
                limit *= 0.5
            if t > limit:
                st.separated = True
                st.torn_tissue = s.on_tissue
                t = 0.0
            self.tension = t
            st.peak_tension = max(st.peak_tension, t)
        elif not gripped:
            self._lift_at_grip = None if lift < 1e-6 else self._lift_at_grip
        self.force_true = f_up + self.p.cross_sensitivity * self.tension + self.external_force_n

    # -- sensing ---------------------------------------------------------
    def _raw_mean(self) -> float:
        p = self.p
        v = p.adc_offset + p.drift_counts_per_s * self.t + p.counts_per_newton * self.force_true
        if p.nonlinearity_counts_per_n2:
            v += p.nonlinearity_counts_per_n2 * self.force_true * self.force_true
        return v

    def read_raw(self) -> int:
        """One ADC conversion of the bridge (noise, quantisation, clipping)."""
        p = self.p
        if p.stuck_sensor_at_s is not None and self.t >= p.stuck_sensor_at_s:
            if self._stuck_raw is None:
                self._stuck_raw = int(round(self._raw_mean()))
            return self._stuck_raw
        v = self._raw_mean() + self.rng.normal(0.0, p.noise_counts)
        return int(min(max(round(v), 0), (1 << p.adc_bits) - 1))

    def newtons(self, raw: int) -> float:
        """Device-side conversion with the device's tare and calibration."""
        return (raw - self.tare_counts) / self.cal_gain

    def motor_states(self) -> tuple[MotorState, MotorState, MotorState]:
        return tuple(  # type: ignore[return-value]
            MotorState(int(round(m.pos)), abs(m.vel) > 1e-6 or (m.mode == "velocity" and m.target_vel != 0),
                       m.stalled, m.limit)
            for m in self.motors
        )


def _clip(v: float, lim: float) -> float:
    return max(-lim, min(lim, v))
