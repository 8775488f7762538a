"""The plucking machine: a hierarchical state machine over the core.

States (``transitions.extensions.HierarchicalMachine``)::

    idle -> cycle { detect -> approach -> clamp -> pull -> open -> reset } -> stopped
                                                                  \\-> fault

The control law is the paper's (2.2.3): close both gripper pairs until the
clamping force reaches 4 N (fast travel, slow once the jaws touch), hold the
lower pair, pull the upper pair up with A-switch and A-pull at the same angular
velocity until the shoot separates, open, wait until the force reads ~0 N,
reset (home), detect the next target.

The machine never touches a device, a clock or a thread: it reacts to the
core's calls (:meth:`on_event`, :meth:`on_detector`, :meth:`on_timeout`) and
acts through the core (commands, positioner moves, deadlines, detectors), so
everything it does is recorded and replayable.
"""
from __future__ import annotations

from collections import Counter
from typing import Any

from transitions.extensions import HierarchicalMachine

from teapluck.drivers.finger import EmergencyStop, Home, MoveTo, Stop, SyncPull, Tare, Velocity
from teapluck.runtime.clock import ms, s
from teapluck.runtime.config import Config
from teapluck.runtime.core import Core
from teapluck.runtime.detectors import DropFromPeak, MotorFlag, MotorsAt, RisingThreshold, SettledBelow
from teapluck.runtime.events import (
    Detections, DeviceFault, Event, LinkLost, PositionerArrived, Start, StopRequest,
)
from teapluck.runtime.geometry import Homography
from teapluck.vision.targets import Target

PHASES = ["detect", "approach", "clamp", "pull", "open", "reset"]
STATES: list[Any] = ["idle", {"name": "cycle", "children": PHASES}, "fault", "stopped"]
TRANSITIONS: list[dict[str, Any]] = [
    {"trigger": "start", "source": "idle", "dest": "cycle_detect"},
    {"trigger": "target_found", "source": "cycle_detect", "dest": "cycle_approach"},
    {"trigger": "no_target", "source": "cycle_detect", "dest": "stopped"},
    {"trigger": "arrived", "source": "cycle_approach", "dest": "cycle_clamp"},
    {"trigger": "near", "source": "cycle_clamp", "dest": None, "after": "_close_slowly"},
    {"trigger": "force_reached", "source": "cycle_clamp", "dest": "cycle_pull"},
    {"trigger": "closed_empty", "source": "cycle_clamp", "dest": "cycle_open"},
    {"trigger": "crushed", "source": "cycle_clamp", "dest": "cycle_open"},
    {"trigger": "separated", "source": "cycle_pull", "dest": "cycle_open"},
    {"trigger": "pull_done", "source": "cycle_pull", "dest": "cycle_open"},
    {"trigger": "released", "source": "cycle_open", "dest": "cycle_reset"},
    {"trigger": "homed", "source": "cycle_reset", "dest": "cycle_detect", "unless": "done"},
    {"trigger": "homed", "source": "cycle_reset", "dest": "stopped", "conditions": "done"},
    {"trigger": "timeout", "source": "cycle", "dest": "fault"},
    {"trigger": "fail", "source": ["idle", "cycle"], "dest": "fault"},
    {"trigger": "stop", "source": ["idle", "cycle", "fault"], "dest": "stopped"},
]
OUTCOMES = ("success", "clamp_broken", "slipping", "incomplete", "no_target", "fault")
"""Table 5's categories (success, clips broken, slipping, incomplete) plus the
two a run adds: no target found, and an attempt ended by a fault."""


def build_machine(model: Any, initial: str = "idle") -> HierarchicalMachine:
    """The machine's structure alone; used by :class:`Plucker` and to draw the
    diagram in the README (:mod:`teapluck.runtime.diagram`)."""
    return HierarchicalMachine(
        model=model, states=STATES, transitions=TRANSITIONS, initial=initial,
        auto_transitions=False, queued=True, ignore_invalid_triggers=True,
        send_event=True, before_state_change="_record_transition",
    )


class Plucker:
    """The model of the machine: the control law and the attempt bookkeeping."""

    state: str

    def __init__(self, core: Core, config: Config) -> None:
        self.core = core
        self.cfg = config
        c = config.control
        self.spm = c.steps_per_mm
        self.homography = Homography(config.positioner.homography)
        self.attempts: list[dict[str, Any]] = []
        self.target: Target | None = None
        self._attempt: dict[str, Any] | None = None
        self._why = ""
        self.machine = build_machine(self)
        core.attach(self)

    # -- inputs from the core ---------------------------------------------------
    def on_event(self, ev: Event) -> None:
        if isinstance(ev, Detections):
            self._on_detections(ev)
        elif isinstance(ev, Start):
            self._fire("start", "operator start")
        elif isinstance(ev, StopRequest):
            self._fire("stop", ev.reason)
        elif isinstance(ev, PositionerArrived):
            self._fire("arrived", f"at ({ev.x_mm:.2f}, {ev.y_mm:.2f}) mm")
        elif isinstance(ev, LinkLost):
            self._fire("fail", f"link lost: {ev.reason}")
        elif isinstance(ev, DeviceFault):
            self._fire("fail", f"device fault {ev.code}: {ev.message}".rstrip(": "))

    def on_detector(self, name: str, trigger: str) -> None:
        det_value = self.core.last_force.newtons if self.core.last_force else 0.0
        if trigger == "contact":  # touched before the slow-down gap: slow now
            self.core.disarm_detector("near")
            trigger = "near"
        if trigger == "overforce":
            self._fire("fail", f"overforce: {det_value:.2f} N > {self.cfg.control.overforce_n} N")
            return
        if trigger == "stalled":
            self._fire("fail", "motor stalled")
            return
        det = self.core.last_force
        self._fire(trigger, f"{name} detector at {det_value:.3f} N" if det else f"{name} detector")

    def on_timeout(self, name: str) -> None:
        if name == "detect":
            self._fire("no_target", "no target found in time")
        elif name == "sensor_stale":
            self._fire("fail", f"force sensor stale (no sample for {self.cfg.timeouts.sensor_stale_ms} ms)")
        else:
            self._fire("timeout", f"{name} timed out")

    def _fire(self, trigger: str, why: str) -> None:
        self._why = why
        self.trigger(trigger)  # type: ignore[attr-defined]

    # -- bookkeeping ------------------------------------------------------
    def _record_transition(self, event: Any) -> None:
        t = event.transition
        self.core.record("transition", {"trigger": event.event.name, "source": t.source,
                                        "dest": t.dest or t.source, "internal": t.dest is None,
                                        "why": self._why})

    def done(self, event: Any = None) -> bool:
        return len(self.attempts) >= self.cfg.run.plucks

    def _sps(self, mm_s: float) -> float:
        return round(mm_s * self.spm, 6)

    def _phase_timeout(self, phase: str) -> None:
        self.core.arm_timeout(phase, s(getattr(self.cfg.timeouts, f"{phase}_s")))

    def _end_phase(self, event: Any) -> None:
        for p in PHASES:
            self.core.cancel_timeout(p)
        self.core.clear_detectors()

    def _close_attempt(self, outcome: str, detail: str = "") -> None:
        a = self._attempt
        if a is None:
            return
        a.update(outcome=outcome, detail=detail or a.get("detail", ""))
        self.attempts.append(a)
        self.core.record("attempt", a)
        self._attempt = None

    def summary(self) -> dict[str, Any]:
        counts = Counter(a["outcome"] for a in self.attempts)
        n = len(self.attempts)
        return {"attempts": n, "counts": {k: counts.get(k, 0) for k in OUTCOMES},
                "success_rate": (counts.get("success", 0) / n) if n else 0.0}

    # -- states -----------------------------------------------------------
    def on_exit_idle(self, event: Any) -> None:
        if self.cfg.control.tare_on_start:
            self.core.command(Tare())
        self.core.arm_stale_watch()

    def on_enter_cycle_detect(self, event: Any) -> None:
        self._phase_timeout("detect")

    def _on_detections(self, ev: Detections) -> None:
        if self.state != "cycle_detect" or not ev.targets:
            return
        self.target = choose_target(ev.targets)
        self._attempt = {"attempt": len(self.attempts) + 1, "target": self.target.to_dict(),
                         "frame_index": ev.frame_index, "clamp_force_n": 0.0,
                         "peak_force_n": 0.0, "pull_mm": 0.0, "detail": ""}
        self._fire("target_found", f"{len(ev.targets)} targets in frame {ev.frame_index}")

    def on_exit_cycle_detect(self, event: Any) -> None:
        self._end_phase(event)

    def on_enter_cycle_approach(self, event: Any) -> None:
        assert self.target is not None
        x, y = self.homography.apply(*self.target.picking_point)
        self._phase_timeout("approach")
        self.core.move_positioner(round(x, 6), round(y, 6))

    def on_exit_cycle_approach(self, event: Any) -> None:
        self._end_phase(event)

    def on_enter_cycle_clamp(self, event: Any) -> None:
        """Close both pairs: fast down to the slow-down gap, then slowly until
        the clamping force reaches its target (a speed profile keeps the
        overshoot bounded whatever the stem's diameter)."""
        c = self.cfg.control
        self._phase_timeout("clamp")
        near = int(round((c.gap_open_mm - c.slow_gap_mm) * self.spm))
        self.core.arm_detector("near", MotorsAt("near", {"a_switch": near, "b_switch": near}))
        self.core.arm_detector("contact", RisingThreshold("contact", c.contact_force_n))
        self.core.arm_detector("clamp", RisingThreshold("force_reached", c.clamp_force_n))
        self.core.arm_detector("overforce", RisingThreshold("overforce", c.overforce_n))
        self.core.arm_detector("closed", MotorFlag("closed_empty", ("a_switch", "b_switch"), "limit"))
        self.core.arm_detector("stall", MotorFlag("stalled", ("a_switch", "b_switch"), "stalled"))
        for m in ("a_switch", "b_switch"):
            self.core.command(MoveTo(m, near, self._sps(c.fast_close_mm_s)))

    def _close_slowly(self, event: Any) -> None:
        self.core.disarm_detector("contact")
        self.core.disarm_detector("near")
        self.core.command(Velocity(("a_switch", "b_switch"), self._sps(self.cfg.control.slow_close_mm_s)))

    def on_exit_cycle_clamp(self, event: Any) -> None:
        # Hold: both pairs stop where they are; the lower pair stays put from here on.
        self.core.command(Stop(("a_switch", "b_switch")))
        f = self.core.last_force.newtons if self.core.last_force else 0.0
        if self._attempt is not None:
            self._attempt["clamp_force_n"] = round(f, 4)
        self._end_phase(event)

    def on_enter_cycle_pull(self, event: Any) -> None:
        c = self.cfg.control
        self._phase_timeout("pull")
        steps = int(round(c.pull_mm * self.spm))
        ms_ = self.core.last_motors
        a_pull = ms_.motor("a_pull").position if ms_ else 0
        self._sep = DropFromPeak("separated", c.separation_keep_fraction, c.separation_min_rise_n)
        self.core.arm_detector("separation", self._sep)
        self.core.arm_detector("pull_end", MotorsAt("pull_done", {"a_pull": a_pull + steps}))
        self.core.arm_detector("overforce", RisingThreshold("overforce", c.overforce_n))
        self.core.arm_detector("stall", MotorFlag("stalled", ("a_switch", "a_pull"), "stalled"))
        self.core.command(SyncPull(steps, self._sps(c.pull_mm_s)))

    def on_exit_cycle_pull(self, event: Any) -> None:
        self.core.command(Stop(("a_switch", "a_pull")))
        ms_ = self.core.last_motors
        if self._attempt is not None:
            self._attempt["peak_force_n"] = round(max(self._sep.peak, 0.0), 4)
            if ms_:
                self._attempt["pull_mm"] = round(ms_.motor("a_pull").position / self.spm, 4)
        self._end_phase(event)

    def on_enter_cycle_open(self, event: Any) -> None:
        c = self.cfg.control
        trig = event.event.name
        self._pending_detail = self._why
        self._pending = {"separated": "success", "pull_done": "slipping",
                         "crushed": "clamp_broken", "closed_empty": "no_target"}.get(trig, "fault")
        self._phase_timeout("open")
        ms_ = self.core.last_motors
        a_pull = ms_.motor("a_pull").position if ms_ else 0
        self.core.arm_detector("release", SettledBelow("released", c.release_force_n, c.release_samples))
        self.core.command(MoveTo("a_switch", a_pull, self._sps(c.open_mm_s)))
        self.core.command(MoveTo("b_switch", 0, self._sps(c.open_mm_s)))

    def on_exit_cycle_open(self, event: Any) -> None:
        self._end_phase(event)

    def on_enter_cycle_reset(self, event: Any) -> None:
        self._close_attempt(self._pending, self._pending_detail)
        self._phase_timeout("reset")
        self.core.arm_detector("home", MotorsAt("homed", {"a_switch": 0, "a_pull": 0, "b_switch": 0}))
        self.core.command(Home(self._sps(self.cfg.control.home_mm_s)))

    def on_exit_cycle_reset(self, event: Any) -> None:
        self._end_phase(event)

    def on_enter_fault(self, event: Any) -> None:
        # Safe action first: stop every motor and open the grippers.
        self.core.command(EmergencyStop())
        self._end_phase(event)
        self.core.disarm_stale_watch()
        self._close_attempt("fault", self._why)
        self.core.finish(f"fault: {self._why}")

    def on_enter_stopped(self, event: Any) -> None:
        src = event.transition.source
        if event.event.name == "stop" and src.startswith("cycle_") and src != "cycle_detect":
            self.core.command(EmergencyStop())  # stopped mid-pluck: make safe
        if event.event.name == "no_target" and self._attempt is None:
            self._attempt = {"attempt": len(self.attempts) + 1, "target": None, "detail": ""}
        if event.event.name in ("no_target",):
            self._close_attempt("no_target", self._why)
        elif self._attempt is not None:
            self._close_attempt("fault", self._why)
        self._end_phase(event)
        self.core.disarm_stale_watch()
        if event.event.name == "homed":
            self.core.finish(f"completed {len(self.attempts)} attempts")
        else:
            self.core.finish(self._why or "stopped")


def choose_target(targets: tuple[Target, ...]) -> Target:
    """Most confident first; ties by larger area, then leftmost, then topmost:
    a total order, so the choice is deterministic."""
    return min(targets, key=lambda t: (-t.confidence, -t.area, t.picking_point[0], t.picking_point[1]))
