"""What every rig command shares: a connected finger and an event sink that
keeps what the command needs to look at (recent force samples, the latest
motor status, device faults), optionally recording everything like a run.

Why a sink of its own rather than the core: bring-up commands talk to the
finger directly, before there is a configuration worth running the machine
with, and they wait on the device's answers (a position reached, a fault
raised) rather than reacting to them.
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

from teapluck.drivers.finger import Finger
from teapluck.drivers.serial_finger import SerialFinger
from teapluck.runtime.config import Config
from teapluck.runtime.recorder import Recorder
from teapluck.vocab.clock import Clock, MonotonicClock
from teapluck.vocab.commands import Command, SetCalibration
from teapluck.vocab.errors import DeviceError
from teapluck.vocab.events import MOTORS, DeviceFault, Event, ForceSample, LinkLost, MotorStatus

G = 9.80665  # standard gravity, m/s^2: a reference mass's weight in newtons


class RigError(DeviceError):
    """A rig procedure could not be carried out (device refused, no data,
    bad input); the message says what to do."""


class RigSink:
    """Collects a connected finger's events for a rig procedure.

    Force samples are kept in a bounded window with absolute indices, so a
    caller can mark "now" (:attr:`n_force`) and later take only samples that
    arrived after the mark. With a ``recorder`` every event is also recorded
    as an input with an increasing ``seq`` (as the core would), and
    :meth:`record_command` logs what the finger was told.
    """

    def __init__(self, recorder: Recorder | None = None, keep: int = 200_000) -> None:
        self.cond = threading.Condition()
        self.recorder = recorder
        self.seq = 0
        self.forces: deque[ForceSample] = deque(maxlen=keep)
        self.n_force = 0  # absolute count of force samples ever received
        self.status: MotorStatus | None = None
        self.n_status = 0
        self.faults: list[DeviceFault] = []
        self.lost: LinkLost | None = None

    def __call__(self, ev: Event) -> None:
        with self.cond:
            self.seq += 1
            if self.recorder is not None:
                self.recorder.input(self.seq, ev)
            if isinstance(ev, ForceSample):
                self.forces.append(ev)
                self.n_force += 1
            elif isinstance(ev, MotorStatus):
                self.status = ev
                self.n_status += 1
            elif isinstance(ev, DeviceFault):
                self.faults.append(ev)
            elif isinstance(ev, LinkLost):
                self.lost = ev
            self.cond.notify_all()

    def wait_for(self, pred: Callable[["RigSink"], bool], timeout: float) -> bool:
        """Block until ``pred(self)`` holds (re-checked on every event), the
        link is lost or ``timeout`` passes; returns whether it holds."""
        with self.cond:
            self.cond.wait_for(lambda: pred(self) or self.lost is not None, timeout)
            return pred(self)

    def since(self, index: int) -> list[ForceSample]:
        """Force samples with absolute index >= ``index`` still in the window."""
        with self.cond:
            first = self.n_force - len(self.forces)
            start = max(0, index - first)
            return list(self.forces)[start:]

    def positions(self) -> tuple[int, int, int] | None:
        with self.cond:
            st = self.status
        return None if st is None else tuple(m.position for m in st.motors)  # type: ignore[return-value]

    def last_force(self) -> ForceSample | None:
        with self.cond:
            return self.forces[-1] if self.forces else None

    def record_command(self, t_ns: int, cmd: Command) -> None:
        if self.recorder is not None:
            with self.cond:
                seq = self.seq
            self.recorder.output("command", {"seq": seq, "t_ns": t_ns, **cmd.to_dict()})

    def record_error(self, t_ns: int, where: str, error: str) -> None:
        if self.recorder is not None:
            with self.cond:
                seq = self.seq
            self.recorder.output("error", {"seq": seq, "t_ns": t_ns, "where": where, "error": error})


class Link:
    """A connected finger with its sink and clock; ``send`` records the
    command before sending it (a refused command is in the log too)."""

    def __init__(self, finger: Finger, sink: RigSink, clock: Clock) -> None:
        self.finger, self.sink, self.clock = finger, sink, clock

    def send(self, cmd: Command) -> None:
        self.sink.record_command(self.clock.now_ns(), cmd)
        self.finger.send(cmd)

    def mark(self) -> int:
        """A point in the force stream: samples after it were taken after
        every command sent so far was executed (a PING round trip orders
        them, since the device answers in stream order)."""
        ping = getattr(self.finger, "ping", None)
        if ping is not None:
            ping()
        with self.sink.cond:
            return self.sink.n_force

    def collect(self, n: int, *, settle_s: float = 0.0, timeout_s: float = 10.0) -> list[ForceSample]:
        """``n`` force samples taken after now (+ ``settle_s`` of device time
        to let a swinging weight come to rest). Raises :class:`RigError` when
        they do not arrive in time."""
        start = self.mark()
        first_us: list[int] = []

        def enough(s: RigSink) -> bool:
            got = s.since(start)
            if not got:
                return False
            if not first_us:
                first_us.append(got[0].device_us)
            t0 = first_us[0] + int(settle_s * 1e6)
            return sum(1 for e in got if e.device_us >= t0) >= n

        if not self.sink.wait_for(enough, timeout_s + settle_s):
            got = len(self.sink.since(start))
            why = f"link lost: {self.sink.lost.reason}" if self.sink.lost else "is the sensor streaming?"
            raise RigError(f"wanted {n} force samples, got {got} in {timeout_s + settle_s:g} s ({why})")
        got = self.sink.since(start)
        t0 = got[0].device_us + int(settle_s * 1e6)
        return [e for e in got if e.device_us >= t0][:n]


@dataclass(frozen=True)
class SoftLimits:
    """Where each motor may be jogged, in steps: the finger's geometry, not
    the device's hard limits, so a jog never drives a jaw into the other or
    the mandrel off its travel.

    A-switch closes the upper pair *relative to* A-pull (its limit moves with
    A-pull); B-switch closes the lower pair from home; A-pull lifts.
    """

    steps_per_mm: float
    gap_open_mm: float
    min_gap_mm: float = 0.0
    max_lift_mm: float = 25.0

    @classmethod
    def from_config(cls, cfg: Config, *, min_gap_mm: float = 0.0, max_lift_mm: float = 25.0) -> "SoftLimits":
        return cls(cfg.control.steps_per_mm, cfg.control.gap_open_mm, min_gap_mm, max_lift_mm)

    @property
    def close_steps(self) -> int:
        return int((self.gap_open_mm - self.min_gap_mm) * self.steps_per_mm)

    def range(self, motor: str, positions: tuple[int, int, int]) -> tuple[int, int]:
        """Allowed absolute positions of ``motor`` given the others'."""
        if motor == "a_switch":
            base = positions[MOTORS.index("a_pull")]
            return base, base + self.close_steps
        if motor == "b_switch":
            return 0, self.close_steps
        if motor == "a_pull":
            return 0, int(self.max_lift_mm * self.steps_per_mm)
        raise RigError(f"unknown motor {motor!r}; the motors are {', '.join(MOTORS)}")

    def check(self, motor: str, target: int, positions: tuple[int, int, int]) -> None:
        """Raise :class:`RigError` naming the limit if ``target`` is outside."""
        lo, hi = self.range(motor, positions)
        if lo <= target <= hi:
            return
        spm = self.steps_per_mm
        what = {"a_switch": f"closing of the upper pair relative to a_pull (at {lo} steps); beyond "
                            f"{hi} steps the jaws would be pressed together",
                "b_switch": "closing of the lower pair from home; beyond it the jaws would be pressed together",
                "a_pull": "lift of the mandrel"}[motor]
        side = "below home/open" if target < lo else "past the limit"
        raise RigError(f"refused: {motor} to {target} steps ({target / spm:.2f} mm) is {side}: the soft "
                       f"limit is {lo}..{hi} steps ({lo / spm:.2f}..{hi / spm:.2f} mm), the {what}")


def firmware_line(info: dict[str, Any]) -> str:
    return (f"{info.get('firmware', '?')} {info.get('firmware_version', '?')} "
            f"(protocol {info.get('protocol', '?')}, adc {info.get('adc_bits', '?')} bits, "
            f"max {info.get('max_speed', '?')} steps/s)")


def open_link(port: str, cfg: Config, *, recorder: Recorder | None = None,
              apply_calibration: bool = True, clock: Clock | None = None) -> Link:
    """Connect a :class:`~teapluck.drivers.serial_finger.SerialFinger` on
    ``port`` as a live run does (rates from ``cfg.finger``; the configured
    calibration sent when there is one). Raises
    :class:`~teapluck.drivers.finger.FingerConnectError` with what to do."""
    clock = clock or MonotonicClock()
    sink = RigSink(recorder)
    finger = SerialFinger(port, clock, **cfg.finger.serial_options())
    finger.connect(sink)
    link = Link(finger, sink, clock)
    cal = cfg.calibration
    if apply_calibration and cal.counts_per_newton > 0:
        try:
            link.send(SetCalibration(cal.counts_per_newton, cal.zero_counts))
        except Exception:
            finger.close()
            raise
    return link
