"""The plucking machine: a hierarchical state machine over the core.

One file, past the usual length, because it is one thing: the states, their
transitions and the ``on_enter_*``/``on_exit_*`` callbacks the transitions
call by name are read and changed together.

States (``transitions.extensions.HierarchicalMachine``; the README's diagram is
drawn from :data:`STATES` and :data:`TRANSITIONS`)::

    idle -> cycle { detect -> approach -> clamp -> pull -> open -> reset } -> stopped
            fault { overforce, slip, stem_lost, link_lost, sensor_stale, sensor_stuck,
                    timeout, motor_stall, device }

The control law is the paper's (2.2.3): close both gripper pairs until the
clamping force reaches 4 N (fast travel down to a slow-down gap, then slowly,
so the overshoot stays small whatever the stem's diameter), hold the lower
pair, pull the upper pair up with A-switch and A-pull at the same angular
velocity until the shoot separates, open, wait until the force reads ~0 N,
reset (home), detect the next target.

Faults: every transition into a fault state first makes the finger safe
(emergency stop: motors stop, grippers open) -- before any other command of
that step, so the e-stop never waits behind the retries of a stop sent on
leaving the phase -- then follows its recovery policy
(:class:`~teapluck.runtime.config.RecoveryConfig`): ``retry`` the same target,
move to the ``next`` one, or ``halt`` for the operator; a run whose faults
repeat without the finger homing between them halts too. A stop request
(Ctrl-C, SIGTERM, operator) is reachable from every state.

Outcomes (Table 5 plus two): ``success`` and ``incomplete`` are told apart by
the camera -- after the pluck, the first fresh frame is searched for a target
where the plucked one was; ``clamp_broken`` is a collapse of the force while
closing (the stem gave way); ``slipping`` is a pull that ran its full travel
without the separation signature, or lost the stem; ``no_target``; ``fault``.

The machine never touches a device, a clock or a thread: it reacts to the
core's calls (:meth:`Plucker.on_event`, :meth:`~Plucker.on_detector`,
:meth:`~Plucker.on_timeout`) and acts through the core, so everything it does
is recorded and replayable.
"""
from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import replace
from typing import Any

from transitions.extensions import HierarchicalMachine

from teapluck.runtime.config import Config
from teapluck.runtime.core import Core
from teapluck.runtime.detectors import (
    DropFromPeak,
    FrozenRaw,
    MotorFlag,
    MotorsAt,
    RisingThreshold,
    SettledBelow,
)
from teapluck.runtime.geometry import Homography
from teapluck.vocab.clock import ms, s
from teapluck.vocab.commands import (
    ClearFault,
    EmergencyStop,
    GuardedClose,
    Home,
    MoveTo,
    Stop,
    SyncPull,
    Tare,
    Velocity,
)
from teapluck.vocab.events import (
    Detections,
    DeviceFault,
    Event,
    ForceSample,
    GuardDone,
    LinkLost,
    PositionerArrived,
    Start,
    StopRequest,
)
from teapluck.vocab.faults import FAULTS
from teapluck.vocab.messages import Attempt
from teapluck.vocab.targets import Target

PHASES = ["detect", "approach", "clamp", "pull", "open", "reset"]
STATES: list[Any] = ["idle", {"name": "cycle", "children": PHASES},
                     {"name": "fault", "children": list(FAULTS)}, "stopped"]
_ACTIVE = ["idle", "cycle", "fault"]
TRANSITIONS: list[dict[str, Any]] = [
    {"trigger": "start", "source": "idle", "dest": "cycle_detect"},
    {"trigger": "target_found", "source": "cycle_detect", "dest": "cycle_approach"},
    {"trigger": "done", "source": "cycle_detect", "dest": "stopped"},
    {"trigger": "no_target", "source": "cycle_detect", "dest": "stopped"},
    {"trigger": "arrived", "source": "cycle_approach", "dest": "cycle_clamp"},
    {"trigger": "near", "source": "cycle_clamp", "dest": None, "after": "_close_slowly"},
    {"trigger": "force_reached", "source": "cycle_clamp", "dest": "cycle_pull"},
    {"trigger": "pull_started", "source": "cycle_pull", "dest": None, "after": "_watch_separation"},
    {"trigger": "crushed", "source": "cycle_clamp", "dest": "cycle_open"},
    {"trigger": "separated", "source": "cycle_pull", "dest": "cycle_open"},
    {"trigger": "released", "source": "cycle_open", "dest": "cycle_reset"},
    {"trigger": "homed", "source": "cycle_reset", "dest": "cycle_detect"},
    # faults: each names its state
    {"trigger": "overforce", "source": "cycle", "dest": "fault_overforce"},
    {"trigger": "slipped", "source": "cycle_pull", "dest": "fault_slip"},
    {"trigger": "stem_lost", "source": ["cycle_clamp", "cycle_pull"], "dest": "fault_stem_lost"},
    {"trigger": "timeout", "source": "cycle", "dest": "fault_timeout"},
    {"trigger": "stalled", "source": "cycle", "dest": "fault_motor_stall"},
    {"trigger": "link_lost", "source": _ACTIVE, "dest": "fault_link_lost"},
    {"trigger": "sensor_stale", "source": ["cycle", "fault"], "dest": "fault_sensor_stale"},
    {"trigger": "sensor_stuck", "source": "cycle", "dest": "fault_sensor_stuck"},
    {"trigger": "device_fault", "source": _ACTIVE, "dest": "fault_device"},
    {"trigger": "recover", "source": "fault", "dest": "cycle_reset"},
    {"trigger": "stop", "source": _ACTIVE, "dest": "stopped"},
]
OUTCOMES = ("success", "clamp_broken", "slipping", "incomplete", "no_target", "fault")
"""Table 5's categories (success, clips broken, slipping, incomplete) plus the
two a run adds: no target found, and an attempt ended by a fault."""
FAULT_OUTCOME = {"slip": "slipping", "stem_lost_pull": "slipping"}
RECENT = 200  # attempts kept in memory for the final table; counts are kept for all


def build_machine(model: Any, initial: str = "idle") -> HierarchicalMachine:
    """The machine's structure alone; used by :class:`Plucker` and to draw the
    diagram in the README (:mod:`teapluck.runtime.diagram`)."""
    return HierarchicalMachine(
        model=model, states=STATES, transitions=TRANSITIONS, initial=initial,
        auto_transitions=False, queued=True, ignore_invalid_triggers=True,
        send_event=True, before_state_change=["_record_transition", "_safe_first"],
    )


class Plucker:
    """The model of the machine: the control law and the attempt bookkeeping."""

    state: str

    def __init__(self, core: Core, config: Config) -> None:
        self.core = core
        self.cfg = config
        self.spm = config.control.steps_per_mm
        self.homography = Homography(config.positioner.homography)
        self.counts: Counter[str] = Counter()
        self.n_attempts = 0
        self.recent: deque[Attempt] = deque(maxlen=RECENT)
        self.target: Target | None = None
        self._attempt: Attempt | None = None
        self._verify: Attempt | None = None  # a pluck waiting for the camera's look
        self._retry: tuple[Target, int] | None = None
        # targets given up on: (picking point, attempt number, radius, attempts it
        # lasts); forgotten after recovery.forget_after attempts (the canopy moves;
        # a new bush comes), times forget_backoff for each earlier give-up there
        self._excluded: deque[tuple[tuple[float, float], int, float, float]] = deque(maxlen=64)
        self._given_up: deque[tuple[tuple[float, float], float]] = deque(maxlen=256)  # every give-up, kept
        self._detect_since = 0
        self._why = ""
        self._end_trigger = ""
        self._end_why = ""
        self._held = False
        self._sep: DropFromPeak | None = None
        self._stuck: FrozenRaw | None = None
        self._estop_seq = -1  # the core step whose transition sent the e-stop
        self._unhomed_faults = 0  # faults since the finger last homed
        # protocol 2: the device stops the clamp (guarded close) and reports the force at the stop
        self._device_stop = config.control.clamp_mode == "force" and config.control.clamp_stop == "device"
        self._stop_force: float | None = None
        self._device_latched = False  # the device latched an overforce fault: clear it before homing
        self.machine = build_machine(self)
        core.attach(self)

    @property
    def attempts(self) -> list[Attempt]:
        """The most recent attempts (all of them for runs under ``RECENT``)."""
        return list(self.recent)

    # -- inputs from the core ---------------------------------------------------
    def on_event(self, ev: Event) -> None:
        if isinstance(ev, Detections):
            self._on_detections(ev)
        elif isinstance(ev, Start):
            self._fire("start", "operator start")
        elif isinstance(ev, StopRequest):
            self._fire("stop", f"stop requested: {ev.reason}")
        elif isinstance(ev, PositionerArrived):
            self._fire("arrived", f"at ({ev.x_mm:.2f}, {ev.y_mm:.2f}) mm")
        elif isinstance(ev, LinkLost):
            if self.state != "fault_link_lost":  # the driver and a failed write may both say so
                self._fire("link_lost", f"link lost: {ev.reason}")
        elif isinstance(ev, GuardDone):
            self._on_guard_done(ev)
        elif isinstance(ev, DeviceFault) and ev.code == "overforce":
            # the device stopped and opened on its own force limit: the machine's overforce
            # fault (ignored if the host's detector got there first)
            self._device_latched = True
            self._fire("overforce", f"device overforce: {ev.message}")
        elif isinstance(ev, DeviceFault):
            self._fire("device_fault", f"device fault {ev.code}: {ev.message}".rstrip(": "))
        elif isinstance(ev, ForceSample):  # the core hands over only non-finite samples
            if self.state != "fault_device":
                self._fire("device_fault", f"device sent a non-finite force: {ev.newtons} N "
                                           f"(raw {ev.raw} counts)")

    def on_detector(self, name: str, trigger: str) -> None:
        f = self.core.last_force.newtons if self.core.last_force is not None else 0.0
        if trigger == "contact":  # touched before the slow-down gap: slow now
            trigger = "near"
        elif trigger == "force_reached" and self.state == "cycle_clamp":
            # The stop is the time-critical act of the control law: it leaves
            # before any of the machine's bookkeeping for the transition.
            # (An overforce needs no stop: its fault sends the e-stop first.)
            self._hold()
        why = {
            "overforce": f"overforce: {f:.2f} N > {self.cfg.control.overforce_n} N",
            "stalled": "a motor reports a stall",
            "stem_lost": "stem lost: " + ("jaws closed on nothing" if self.state == "cycle_clamp"
                                          else "force fell to 0 N while pulling"),
            "slipped": "pull ran its full travel without separating",
            "sensor_stuck": self._stuck_why(),
        }.get(trigger, f"{name} detector at {f:.3f} N")
        self._fire(trigger, why)

    def on_timeout(self, name: str) -> None:
        if name == "detect":
            self._fire("no_target", "no target found in time")
        elif name == "sensor_stale":
            self._fire("sensor_stale", f"force sensor stale: no sample for "
                                       f"{self.cfg.timeouts.sensor_stale_ms} ms")
        elif name == "recover":
            self._halt("finger did not release in time after a fault")
        else:
            f = self.core.last_force
            reading = f" (force reads {f.newtons:.2f} N)" if f is not None else ""
            self._fire("timeout", f"{name} timed out{reading}")

    def _stuck_why(self) -> str:
        d = self._stuck
        if d is None:
            return "force sensor stuck"
        return (f"force sensor stuck: the raw reading stayed at {int(d.value)} counts for "
                f"{d.samples} samples while the jaws moved")

    def _on_guard_done(self, ev: GuardDone) -> None:
        """The device's guarded close ended; ``reached`` is the clamp's stop
        (the motors already hold); ``limit`` (jaws closed on nothing) and
        ``stalled`` are the machine's stem_lost and stall; ``cancelled`` was
        the host's own doing."""
        if not self._device_stop or self.state != "cycle_clamp":
            return
        if ev.reason == "reached":
            self._held = True
            self._stop_force = ev.newtons
            self._fire("force_reached", f"device stopped the close at {ev.newtons:.3f} N")
        elif ev.reason == "limit":  # the device stopped at the jaws' limit: nothing between them
            self._fire("stem_lost", "stem lost: jaws closed on nothing (the device's guarded close)")
        elif ev.reason == "stalled":
            self._fire("stalled", "a motor stalled in the device's guarded close")

    def _fire(self, trigger: str, why: str) -> None:
        self._why = why
        self.trigger(trigger)  # type: ignore[attr-defined]

    # -- bookkeeping ------------------------------------------------------
    def _record_transition(self, event: Any) -> None:
        t = event.transition
        self.core.record("transition", {"trigger": event.event.name, "source": t.source,
                                        "dest": t.dest or t.source, "internal": t.dest is None,
                                        "why": self._why})

    def _safe_first(self, event: Any) -> None:
        """Entering a fault from outside, or stopping mid-run: the e-stop is
        the first command of the step, before any exit action of the state
        left (a stop of the motors that may wait out its retries on a link
        that has gone quiet)."""
        t = event.transition
        src, dest = t.source, t.dest
        if dest is None or src.startswith("fault"):
            return
        if dest.startswith("fault") or (dest == "stopped" and event.event.name == "stop" and src != "idle"):
            self._estop_seq = self.core.seq
            self.core.command(EmergencyStop())  # motors stop, grippers open

    def _estopped_now(self) -> bool:
        return self._estop_seq == self.core.seq

    def _arm_stuck_watch(self) -> None:
        self._stuck = FrozenRaw("sensor_stuck", ms(self.cfg.timeouts.sensor_stuck_ms))
        self.core.arm_detector("stuck", self._stuck)

    def _sps(self, mm_s: float) -> float:
        return round(mm_s * self.spm, 6)

    def _steps(self, mm: float) -> int:
        return int(round(mm * self.spm))

    def _motor(self, name: str) -> int:
        ms = self.core.last_motors
        return ms.motor(name).position if ms is not None else 0

    def _phase_timeout(self, phase: str) -> None:
        self.core.arm_timeout(phase, s(getattr(self.cfg.timeouts, f"{phase}_s")))

    def _end_phase(self, event: Any = None) -> None:
        for p in PHASES + ["recover"]:
            self.core.cancel_timeout(p)
        self.core.clear_detectors()

    def _close_attempt(self, outcome: str, detail: str = "") -> None:
        a = self._attempt
        if a is None:
            return
        a = replace(a, seq=self.core.seq, t_ns=self.core.now_ns, outcome=outcome, detail=detail)
        self.n_attempts += 1
        self.counts[outcome] += 1
        self.recent.append(a)
        self.core.record("attempt", a.log_fields())
        self._attempt = None

    def summary(self) -> dict[str, Any]:
        n = self.n_attempts
        return {"attempts": n, "counts": {k: self.counts.get(k, 0) for k in OUTCOMES},
                "success_rate": (self.counts.get("success", 0) / n) if n else 0.0}

    def _done(self) -> bool:
        return self.n_attempts >= self.cfg.run.plucks

    # -- idle and detect --------------------------------------------------
    def on_exit_idle(self, event: Any) -> None:
        if event.event.name == "start":
            if self.cfg.control.tare_when_idle:
                self.core.command(Tare())  # nothing clamped yet: zero the gauge
            self.core.arm_stale_watch()

    def on_enter_cycle_detect(self, event: Any) -> None:
        if event.event.name == "homed" and self.cfg.control.tare_when_idle:
            self.core.command(Tare())  # home, open, nothing clamped: re-zero the gauge
        if event.event.name == "homed":
            self._unhomed_faults = 0  # back at a known state: recovery made progress
        self._detect_since = self.core.now_ns
        self._phase_timeout("detect")
        if self._verify is None and self._done():
            self._fire("done", f"completed {self.n_attempts} attempts")

    def _on_detections(self, ev: Detections) -> None:
        if self.state != "cycle_detect" or ev.frame_t_ns < self._detect_since:
            return  # only frames taken after the finger was back home count
        if self._verify is not None:
            self._verify_pluck(ev)
            if self._done():
                self._fire("done", f"completed {self.n_attempts} attempts")
                return
        target = self._choose(ev.targets)
        if target is None:
            return
        self.target = target
        self._attempt = Attempt(seq=0, t_ns=0, attempt=self.n_attempts + 1, outcome="", target=target,
                                detail="", frame_index=ev.frame_index,
                                retry=self._retry[1] if self._retry else 0)
        self._fire("target_found", f"{len(ev.targets)} targets in frame {ev.frame_index}")

    def _same_place(self, t: Target) -> float:
        """How near a detection's picking point must be to ``t``'s to be taken
        for the same shoot, px: the verify radius, or half ``t``'s box
        diagonal when that is more (a small target's outline, and with it its
        picking point, moves from frame to frame by more than the radius)."""
        return max(self.cfg.recovery.verify_radius_px, 0.5 * math.hypot(t.box[2], t.box[3]))

    def _choose(self, targets: tuple[Target, ...]) -> Target | None:
        if self._retry is not None:
            old = self._retry[0]
            r = self._same_place(old)
            near = [t for t in targets if _dist(t.picking_point, old.picking_point) <= r]
            if near:
                return min(near, key=lambda t: _dist(t.picking_point, old.picking_point))
            # not seen where it was: give it up like one that used its retries, so
            # that a detection flickering between two outlines is not retried afresh
            self._retry = None
            self._exclude(old)
        n = self.n_attempts
        if any(n - at > lasts for _, at, _, lasts in self._excluded):
            self._excluded = deque((e for e in self._excluded if n - e[1] <= e[3]), maxlen=self._excluded.maxlen)
        free = tuple(t for t in targets
                     if all(_dist(t.picking_point, p) > radius for p, _, radius, _ in self._excluded))
        return choose_target(free) if free else None

    def _exclude(self, t: Target) -> None:
        """Give ``t`` up: for forget_after attempts, times forget_backoff for
        each earlier give-up at its place, so that a false target (a leaf the
        camera keeps taking for a shoot) comes back ever more rarely."""
        rc = self.cfg.recovery
        before = sum(1 for p, radius in self._given_up if _dist(t.picking_point, p) <= radius)
        radius = self._same_place(t)
        self._given_up.append((t.picking_point, radius))
        lasts = rc.forget_after * rc.forget_backoff ** min(before, 64)
        self._excluded.append((t.picking_point, self.n_attempts, radius, lasts))

    def _verify_pluck(self, ev: Detections) -> None:
        """The camera's view after a separation: is the shoot gone?"""
        v = self._verify
        assert v is not None and v.target is not None
        self._verify = None
        self._attempt = v
        old = v.target
        r = max(self.cfg.recovery.verify_radius_px, 0.5 * max(old.box[2], old.box[3]))
        left = [t for t in ev.targets if _dist(t.centroid, old.centroid) <= r]
        if left:
            self._exclude(old)
            self._close_attempt("incomplete", f"separated, but the camera still sees "
                                              f"{left[0].area} px of it in frame {ev.frame_index}")
        else:
            self._close_attempt("success", f"separated; gone in frame {ev.frame_index}")

    def on_exit_cycle_detect(self, event: Any) -> None:
        self._end_phase()
        if self._verify is not None:  # stopped before the camera could look
            self._attempt = self._verify
            self._verify = None
            self._close_attempt("success", "separated (not verified by the camera)")

    # -- approach, clamp, pull ---------------------------------------------
    def on_enter_cycle_approach(self, event: Any) -> None:
        assert self.target is not None
        x, y = self.homography.apply(*self.target.picking_point)
        self._phase_timeout("approach")
        self.core.move_positioner(round(x, 6), round(y, 6))

    def on_exit_cycle_approach(self, event: Any) -> None:
        self._end_phase()

    def on_enter_cycle_clamp(self, event: Any) -> None:
        """Close both pairs: fast down to the slow-down gap, then slowly until
        the clamping force reaches its target (force mode) or the jaws reach
        the preset gap (stroke mode, the earlier design without feedback)."""
        c = self.cfg.control
        self._held = False
        self._stop_force = None
        self._phase_timeout("clamp")
        near = self._steps(c.gap_open_mm - c.slow_gap_mm)
        arm = self.core.arm_detector
        arm("near", MotorsAt("near", {"a_switch": near, "b_switch": near}))
        arm("contact", RisingThreshold("contact", c.contact_force_n))
        arm("crush", DropFromPeak("crushed", 0.6, 1.0))
        arm("closed", MotorFlag("stem_lost", ("a_switch", "b_switch"), "limit"))
        arm("stall", MotorFlag("stalled", ("a_switch", "b_switch"), "stalled"))
        self._arm_stuck_watch()
        if c.clamp_mode == "force":
            if not self._device_stop:
                arm("clamp", RisingThreshold("force_reached", c.clamp_force_n))
            arm("overforce", RisingThreshold("overforce", c.overforce_n))
        for m in ("a_switch", "b_switch"):
            self.core.command(MoveTo(m, near, self._sps(c.fast_close_mm_s)))

    def _close_slowly(self, event: Any) -> None:
        c = self.cfg.control
        self.core.disarm_detector("contact")
        self.core.disarm_detector("near")
        if self._device_stop:
            self.core.command(GuardedClose(("a_switch", "b_switch"), self._sps(c.slow_close_mm_s),
                                           c.clamp_force_n))
            return
        if c.clamp_mode == "force":
            self.core.command(Velocity(("a_switch", "b_switch"), self._sps(c.slow_close_mm_s)))
            return
        stroke = self._steps(c.gap_open_mm - c.stroke_gap_mm)
        self.core.arm_detector("clamp", MotorsAt("force_reached", {"a_switch": stroke, "b_switch": stroke}))
        for m in ("a_switch", "b_switch"):
            self.core.command(MoveTo(m, stroke, self._sps(c.slow_close_mm_s)))

    def _hold(self) -> None:
        """Both pairs stop where they are; the lower pair stays put from here on
        (nothing to send when this step's e-stop already stopped them)."""
        if not self._held and not self._estopped_now():
            self._held = True
            self.core.command(Stop(("a_switch", "b_switch")))

    def on_exit_cycle_clamp(self, event: Any) -> None:
        self._hold()
        if self._attempt is not None and self._stop_force is not None:  # as the device stopped
            self._attempt = replace(self._attempt, clamped_at_n=round(self._stop_force, 4))
        elif self._attempt is not None and self.core.last_force is not None:
            self._attempt = replace(self._attempt, clamped_at_n=round(self.core.last_force.newtons, 4))
        self._end_phase()

    def on_enter_cycle_pull(self, event: Any) -> None:
        c = self.cfg.control
        self._phase_timeout("pull")
        steps = self._steps(c.pull_mm)
        arm = self.core.arm_detector
        self._sep = None
        arm("started", MotorFlag("pull_started", ("a_pull",), "moving"))
        arm("pull_end", MotorsAt("slipped", {"a_pull": self._motor("a_pull") + steps}))
        arm("lost", SettledBelow("stem_lost", c.contact_force_n, 5))
        if c.clamp_mode == "force":
            arm("overforce", RisingThreshold("overforce", c.overforce_n))
        arm("stall", MotorFlag("stalled", ("a_switch", "a_pull"), "stalled"))
        self._arm_stuck_watch()
        self.core.command(SyncPull(steps, self._sps(c.pull_mm_s)))

    def _watch_separation(self, event: Any) -> None:
        """A-pull is moving, so the hold has taken effect: the clamping force
        from here on is the baseline the separation signature is measured
        against (a baseline taken earlier would miss it whenever the link's
        latency lets the force still rise after the stop was sent)."""
        c = self.cfg.control
        self._sep = DropFromPeak("separated", c.separation_keep_fraction, c.separation_min_rise_n)
        self.core.arm_detector("separation", self._sep)

    def on_exit_cycle_pull(self, event: Any) -> None:
        if not self._estopped_now():
            self.core.command(Stop(("a_switch", "a_pull")))
        if self._attempt is not None:
            if self._sep is not None:
                self._attempt = replace(self._attempt, peak_force_n=round(max(self._sep.peak, 0.0), 4))
            self._attempt = replace(self._attempt, pull_mm=round(self._motor("a_pull") / self.spm, 4))
        self._end_phase()

    # -- open and reset ----------------------------------------------------
    def on_enter_cycle_open(self, event: Any) -> None:
        c = self.cfg.control
        self._end_trigger, self._end_why = event.event.name, self._why
        self._phase_timeout("open")
        self.core.arm_detector("release", SettledBelow("released", c.release_force_n, c.release_samples))
        self.core.arm_detector("stall", MotorFlag("stalled", ("a_switch", "b_switch"), "stalled"))
        self._arm_stuck_watch()
        self.core.command(MoveTo("a_switch", self._motor("a_pull"), self._sps(c.open_mm_s)))
        self.core.command(MoveTo("b_switch", 0, self._sps(c.open_mm_s)))

    def on_exit_cycle_open(self, event: Any) -> None:
        self._end_phase()

    def on_enter_cycle_reset(self, event: Any) -> None:
        if self._attempt is not None and self.target is not None:
            if self._end_trigger == "separated":
                self._retry = None
                if self.cfg.control.verify_with_camera:
                    self._verify = self._attempt  # the camera decides at detect
                    self._attempt = None
                else:
                    self._close_attempt("success", self._end_why + " (not verified by camera)")
            elif self._end_trigger == "crushed":
                self._exclude(self.target)
                self._retry = None
                self._close_attempt("clamp_broken", self._end_why)
        self._end_trigger = ""
        self._phase_timeout("reset")
        self.core.arm_detector("home", MotorsAt("homed", {"a_switch": 0, "a_pull": 0, "b_switch": 0}))
        self.core.arm_detector("stall", MotorFlag("stalled", ("a_switch", "a_pull", "b_switch"), "stalled"))
        if self._device_latched:  # the device refuses to move until its overforce latch is cleared
            self._device_latched = False
            self.core.command(ClearFault())
        self.core.command(Home(self._sps(self.cfg.control.home_mm_s)))

    def on_exit_cycle_reset(self, event: Any) -> None:
        self._end_phase()

    # -- faults -------------------------------------------------------------
    def on_enter_fault(self, event: Any) -> None:
        """Entering any fault from outside: the e-stop has gone out already,
        first of the step (:meth:`_safe_first`)."""

    def _on_fault(self, event: Any) -> None:
        """Entering one fault sub-state: record, then recover or halt."""
        kind = self.state.split("_", 1)[1]
        src = event.transition.source
        self._end_phase()
        had_attempt = self.target is not None and self._attempt is not None
        outcome = "fault"
        if had_attempt:
            key = "stem_lost_pull" if kind == "stem_lost" and src == "cycle_pull" else kind
            outcome = FAULT_OUTCOME.get(key, "fault")
            sep = self._sep
            rise = (sep.peak - sep.base) if sep is not None and sep.base is not None else 0.0
            if key == "stem_lost_pull" and rise < self.cfg.control.separation_min_rise_n:
                # the force collapsed as the pull began, before any tension: the
                # clamp's overshoot crushed the stem
                outcome, self._why = "clamp_broken", "force collapsed as the pull began: stem crushed"
            self._close_attempt(outcome, self._why)
        policy = getattr(self.cfg.recovery, kind)
        self._unhomed_faults += 1
        limit = self.cfg.recovery.max_faults_unhomed
        if policy != "halt" and self._unhomed_faults >= limit:
            self._halt(f"{self._why}; {self._unhomed_faults} faults in a row without the finger "
                       f"homing (recovery.max_faults_unhomed = {limit}): recovery is not working")
            return
        if policy == "halt":
            self._halt(self._why)
            return
        if had_attempt and self.target is not None:
            tries = self._retry[1] + 1 if self._retry else 1
            if outcome != "clamp_broken" and policy == "retry" and tries <= self.cfg.recovery.max_retries:
                self._retry = (self.target, tries)
            else:
                self._retry = None
                self._exclude(self.target)
        c = self.cfg.control
        self.core.arm_timeout("recover", s(self.cfg.timeouts.open_s))
        self.core.arm_detector("release", SettledBelow("recover", c.release_force_n, c.release_samples))

    def on_exit_fault(self, event: Any) -> None:
        self._end_phase()

    def _halt(self, why: str) -> None:
        self._end_phase()
        self.core.disarm_stale_watch()
        self.core.finish(f"fault: {why}")

    def on_enter_stopped(self, event: Any) -> None:
        trig = event.event.name  # stopped mid-run: the e-stop went first (_safe_first)
        if trig == "no_target" and self._attempt is None:
            self._attempt = Attempt(seq=0, t_ns=0, attempt=self.n_attempts + 1, outcome="", target=None, detail="")
            self._close_attempt("no_target", self._why)
        elif self._attempt is not None:
            self._close_attempt("fault", self._why)
        self._end_phase()
        self.core.disarm_stale_watch()
        self.core.finish(self._why or "stopped")


for _f in FAULTS:  # every fault sub-state runs the same entry logic
    setattr(Plucker, f"on_enter_fault_{_f}", Plucker._on_fault)


def _dist(a: tuple[float, float] | list[float], b: tuple[float, float] | list[float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def choose_target(targets: tuple[Target, ...]) -> Target:
    """Most confident first; ties by larger area, then leftmost, then topmost:
    a total order, so the choice is deterministic."""
    return min(targets, key=lambda t: (-t.confidence, -t.area, t.picking_point[0], t.picking_point[1]))
