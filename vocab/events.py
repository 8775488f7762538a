"""Input events: everything that reaches the core from outside it.

Each event is a frozen dataclass with an integer-nanosecond timestamp ``t_ns``
on the core's clock, stamped where it was made (a driver thread, a simulated
device, the clock itself for timeouts). Events carry everything the machine
uses, so that a log of them re-executes the machine exactly
(``docs/log-format.md``). ``to_dict``/``event_from_dict`` are the paired
read/write used by the recorder and the replay source.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

from teapluck.vocab.errors import LogError
from teapluck.vocab.targets import Target

MOTORS = ("a_switch", "a_pull", "b_switch")
"""The three steppers, named as in the paper: point-A switching (upper pair),
point-A pulling (mandrel), point-B switching (lower pair)."""


@dataclass(frozen=True, slots=True)
class Event:
    t_ns: int
    kind: ClassVar[str] = "event"

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind}
        for f in dataclasses.fields(self):
            out[f.name] = _plain(getattr(self, f.name))
        return out


def _plain(v: Any) -> Any:
    if isinstance(v, Target):
        return v.to_dict()
    if isinstance(v, MotorState):
        return dataclasses.asdict(v)
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


@dataclass(frozen=True, slots=True)
class ForceSample(Event):
    """One strain-gauge reading. ``newtons`` is the calibrated clamping force."""

    device_us: int
    raw: int
    newtons: float
    kind: ClassVar[str] = "force"
    nonfinite: ClassVar[tuple[str, ...]] = ("newtons",)  # fields logged as text when not finite

    def to_dict(self) -> dict[str, Any]:
        """As :meth:`Event.to_dict`, with a non-finite ``newtons`` (a device
        fault, logged as received) written as the string ``"nan"``, ``"inf"``
        or ``"-inf"``: JSON has no such numbers."""
        d = Event.to_dict(self)
        f = self.newtons
        if f != f or f in (math.inf, -math.inf):
            d["newtons"] = NONFINITE_TEXT[0 if f != f else (1 if f > 0 else 2)]
        return d


NONFINITE_TEXT = ("nan", "inf", "-inf")
"""How a logged force sample spells a non-finite ``newtons`` (docs/log-format.md)."""


@dataclass(frozen=True, slots=True)
class MotorState:
    position: int  # steps from home
    moving: bool
    stalled: bool = False
    limit: bool = False


@dataclass(frozen=True, slots=True)
class MotorStatus(Event):
    """Status of the three steppers, in :data:`MOTORS` order."""

    device_us: int
    motors: tuple[MotorState, MotorState, MotorState]
    kind: ClassVar[str] = "motors"

    def motor(self, name: str) -> MotorState:
        return self.motors[MOTORS.index(name)]


@dataclass(frozen=True, slots=True)
class Detections(Event):
    """The vision stage's output for one frame (the frame itself is logged
    separately on the camera channel, keyed by ``frame_t_ns``)."""

    frame_index: int
    frame_t_ns: int
    targets: tuple[Target, ...] = ()
    kind: ClassVar[str] = "detections"


@dataclass(frozen=True, slots=True)
class Timeout(Event):
    """A deadline kept by the core has passed; ``t_ns`` is the deadline."""

    name: str
    kind: ClassVar[str] = "timeout"


@dataclass(frozen=True, slots=True)
class Start(Event):
    """Begin plucking (operator, or the CLI on start-up)."""

    kind: ClassVar[str] = "start"


@dataclass(frozen=True, slots=True)
class StopRequest(Event):
    """Stop now and make safe: Ctrl-C, SIGTERM, operator, or end of run."""

    reason: str
    kind: ClassVar[str] = "stop"


@dataclass(frozen=True, slots=True)
class PositionerArrived(Event):
    """The positioner reached the commanded picking point (positioner mm)."""

    x_mm: float
    y_mm: float
    kind: ClassVar[str] = "arrived"


@dataclass(frozen=True, slots=True)
class LinkLost(Event):
    """The finger's link is gone (disconnect, cable, device reset)."""

    reason: str
    kind: ClassVar[str] = "link_lost"


@dataclass(frozen=True, slots=True)
class DeviceFault(Event):
    """The device reported a fault of its own (stall, watchdog, e-stop...)."""

    code: str
    message: str = ""
    kind: ClassVar[str] = "device_fault"


@dataclass(frozen=True, slots=True)
class GuardDone(Event):
    """A guarded close ended on the device (protocol 2): ``reason`` is
    ``reached`` (the force at the stop is ``newtons``, sampled at
    ``device_us``), ``limit`` (jaws closed on nothing), ``stalled`` or
    ``cancelled``."""

    device_us: int
    reason: str
    raw: int
    newtons: float
    kind: ClassVar[str] = "guard_done"


EVENT_TYPES: dict[str, type[Event]] = {
    cls.kind: cls
    for cls in (ForceSample, MotorStatus, Detections, Timeout, Start, StopRequest,
                PositionerArrived, LinkLost, DeviceFault, GuardDone)
}


class EventFormatError(LogError, ValueError):
    """A logged event could not be read back."""


def event_from_dict(d: dict[str, Any]) -> Event:
    """Inverse of :meth:`Event.to_dict`."""
    try:
        cls = EVENT_TYPES[d["kind"]]
    except KeyError as e:
        raise EventFormatError(f"unknown event kind {d.get('kind')!r}") from e
    kw: dict[str, Any] = {}
    try:
        for f in dataclasses.fields(cls):
            v = d[f.name]
            if f.name == "targets":
                v = tuple(Target.from_dict(t) for t in v)
            elif f.name == "motors":
                v = tuple(MotorState(**m) for m in v)
            elif f.name == "newtons" and isinstance(v, str):
                if v not in NONFINITE_TEXT:
                    raise ValueError(f"newtons must be a number or one of {NONFINITE_TEXT}, got {v!r}")
                v = float(v)
            kw[f.name] = v
        return cls(**kw)
    except (KeyError, TypeError, ValueError) as e:
        raise EventFormatError(f"bad {d.get('kind')!r} event: {e}") from e
