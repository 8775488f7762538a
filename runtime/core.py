"""The deterministic core: one thread, one ordered stream of events.

Drivers turn everything into timestamped :mod:`events <teapluck.vocab.events>`
and hand them to an :class:`EventSource`; the :class:`Core` takes them one at
a time, in order, and

1. records the event (every input is logged),
2. keeps its deadlines: a timeout is an event like any other, stamped with the
   deadline's time -- there is no ``threading.Timer`` anywhere,
3. feeds fast signals to the armed detectors, which raise machine triggers
   (a force sample that is not a finite number goes to the machine instead:
   it is a device fault, and no detector or deadline may take it as a reading),
4. hands everything else to the plucking machine.

While an event is dispatched, "now" is that event's timestamp, never the time
the core happens to run at. That is what makes a run a pure function of its
input events: a replay that feeds the logged inputs in the logged order
re-executes the same transitions and commands.
"""
from __future__ import annotations

import math
import queue
from typing import TYPE_CHECKING, Any, Callable, Protocol

from teapluck.drivers.finger import FingerError
from teapluck.runtime.detectors import Detector
from teapluck.vocab.clock import Clock
from teapluck.vocab.events import (
    Event,
    ForceSample,
    LinkLost,
    MotorStatus,
    Timeout,
)
from teapluck.vocab.source import EventSource, SourceExhausted

if TYPE_CHECKING:
    from teapluck.drivers.finger import Finger
    from teapluck.drivers.positioner import Positioner
    from teapluck.runtime.recorder import Recorder
    from teapluck.vocab.commands import Command


class Machine(Protocol):
    """What the core drives: the plucking machine
    (:class:`teapluck.runtime.machine.Plucker`) or anything that reacts to
    the same three calls."""

    def on_event(self, ev: Event) -> None:
        """An input event that is not a reading for the detectors."""

    def on_timeout(self, name: str) -> None:
        """The deadline ``name`` armed by the machine has passed."""

    def on_detector(self, name: str, trigger: str) -> None:
        """Detector ``name`` raised machine trigger ``trigger``."""


class QueueSource(EventSource):
    """Live source: driver threads ``put`` events stamped with the live clock."""

    def __init__(self, clock: Clock, maxsize: int = 0) -> None:
        self.clock = clock
        self.queue: queue.Queue[Event] = queue.Queue(maxsize)

    def put(self, ev: Event) -> None:
        self.queue.put(ev)

    inject = put

    def next_event(self, until_ns: int | None) -> Event | None:
        while True:  # a loop, not recursion: a run may sit idle for hours
            if until_ns is None:
                timeout = 0.5
            else:
                timeout = max(0.0, (until_ns - self.clock.now_ns()) / 1e9)
            try:
                return self.queue.get(timeout=timeout)
            except queue.Empty:
                if until_ns is not None and self.clock.now_ns() >= until_ns:
                    return None


class Core:
    """Dispatches events to the machine and carries out what it asks for.

    The machine (:class:`teapluck.runtime.machine.Plucker`) talks back through
    a handful of methods: :meth:`command`, :meth:`move_positioner`,
    :meth:`arm_timeout`/:meth:`cancel_timeout`, :meth:`arm_detector`/
    :meth:`disarm_detector`, :meth:`record` and :meth:`finish`. Each of them
    is a boundary, so each is recorded.
    """

    def __init__(self, source: EventSource, finger: "Finger", positioner: "Positioner",
                 recorder: "Recorder", stale_after_ns: int | None = None) -> None:
        self.source = source
        self.finger = finger
        self.positioner = positioner
        self.recorder = recorder
        self.stale_after_ns = stale_after_ns
        self.seq = 0
        self.now_ns = 0
        self.deadlines: dict[str, int] = {}
        self.detectors: dict[str, Detector] = {}
        self._det_items: tuple[tuple[str, Detector], ...] | None = None
        self.last_force: ForceSample | None = None
        self.last_motors: MotorStatus | None = None
        self.finished = False
        self.exit_reason = ""
        self._machine: Machine | None = None
        self._listeners: list[Callable[[Event], None]] = []

    # -- wiring ------------------------------------------------------------
    def attach(self, machine: Machine) -> None:
        self._machine = machine

    def add_listener(self, fn: Callable[[Event], None]) -> None:
        """Observe every dispatched event (status display, live viewer).
        Listeners must not change anything the machine sees."""
        self._listeners.append(fn)

    # -- the loop ------------------------------------------------------------
    def run(self) -> str:
        """Dispatch until the machine finishes or the source is exhausted."""
        while not self.finished:
            name, due = self._next_deadline()
            try:
                ev = self.source.next_event(due)
            except SourceExhausted:
                self.exit_reason = self.exit_reason or "end of input"
                break
            if ev is None:
                assert name is not None and due is not None
                ev = Timeout(due, name)
            self.dispatch(ev)
        return self.exit_reason

    def dispatch(self, ev: Event) -> None:
        """One step: record, keep deadlines, run detectors, drive the machine."""
        self.seq += 1
        self.now_ns = ev.t_ns
        self.recorder.input(self.seq, ev)
        for fn in self._listeners:
            fn(ev)
        m = self._machine
        assert m is not None, "no machine attached"
        if isinstance(ev, ForceSample):
            if not math.isfinite(ev.newtons):  # NaN/inf from the device: a device fault, never a reading
                m.on_event(ev)
                return
            self.last_force = ev
            if self.stale_after_ns is not None and "sensor_stale" in self.deadlines:
                self.deadlines["sensor_stale"] = ev.t_ns + self.stale_after_ns
            self._run_detectors(ev, m)
        elif isinstance(ev, MotorStatus):
            self.last_motors = ev
            self._run_detectors(ev, m)
        elif isinstance(ev, Timeout):
            due = self.deadlines.get(ev.name)
            if due is not None and due <= ev.t_ns:
                del self.deadlines[ev.name]
                m.on_timeout(ev.name)
        else:
            m.on_event(ev)

    def _run_detectors(self, ev: Event, m: Machine) -> None:
        if not self.detectors:
            return
        if self._det_items is None:  # snapshot, rebuilt only when the set changes
            self._det_items = tuple(self.detectors.items())
        for name, det in self._det_items:
            if isinstance(ev, det.watches) and det.update(ev):
                if self.detectors.get(name) is det:
                    del self.detectors[name]
                    self._det_items = None
                self.record("detector", {"detector": name, "trigger": det.trigger,
                                         "value": round(det.value, 9)})
                m.on_detector(name, det.trigger)
                if self._det_items is None:
                    return  # the machine re-armed: the old set no longer applies to this event

    def _next_deadline(self) -> tuple[str | None, int | None]:
        if not self.deadlines:
            return None, None
        name = min(self.deadlines, key=lambda k: (self.deadlines[k], k))
        return name, self.deadlines[name]

    # -- services for the machine ------------------------------------------------
    def record(self, kind: str, data: dict[str, Any]) -> None:
        """Record an output of the core (transition, command, detection...)."""
        self.recorder.output(kind, {"seq": self.seq, "t_ns": self.now_ns, **data})

    def command(self, cmd: "Command") -> bool:
        """Record and send one finger command; False (and a ``link_lost``
        event for the machine) if it could not be sent."""
        self.record("command", cmd.to_dict())
        try:
            self.finger.send(cmd)
        except FingerError as e:
            self.record("error", {"where": "finger.send", "error": str(e)})
            self.source.inject(LinkLost(self.now_ns, f"command failed: {e}"))
            return False
        return True

    def move_positioner(self, x_mm: float, y_mm: float) -> None:
        self.record("positioner", {"x_mm": x_mm, "y_mm": y_mm})
        self.positioner.move_to(x_mm, y_mm, self.now_ns)

    def arm_timeout(self, name: str, after_ns: int) -> None:
        self.deadlines[name] = self.now_ns + after_ns

    def cancel_timeout(self, name: str) -> None:
        self.deadlines.pop(name, None)

    def arm_stale_watch(self) -> None:
        """Expect a force sample at least every ``stale_after_ns``."""
        if self.stale_after_ns is not None:
            self.deadlines["sensor_stale"] = self.now_ns + self.stale_after_ns

    def disarm_stale_watch(self) -> None:
        self.deadlines.pop("sensor_stale", None)

    def arm_detector(self, name: str, det: Detector) -> None:
        self.detectors[name] = det
        self._det_items = None

    def disarm_detector(self, name: str) -> None:
        if self.detectors.pop(name, None) is not None:
            self._det_items = None

    def clear_detectors(self) -> None:
        if self.detectors:
            self.detectors.clear()
            self._det_items = None

    def finish(self, reason: str) -> None:
        self.finished = True
        self.exit_reason = reason


__all__ = ["Core", "Machine", "QueueSource"]
