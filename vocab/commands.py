"""The finger's commands: what the host tells the motors.

Commands are motor-level, close to the wire protocol, so that the host owns the
control law and a log of commands says exactly what the motors were told.
Positions are in motor steps from home; speeds in steps per second. Closing a
gripper pair is a positive switch-motor move; the pull is a positive move of
A-switch and A-pull together at the same angular velocity (the paper, 2.2.1).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

from teapluck.vocab.events import MOTORS


@dataclass(frozen=True, slots=True)
class Command:
    name: ClassVar[str] = "command"

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            d[f.name] = list(v) if isinstance(v, tuple) else v
        return d


@dataclass(frozen=True, slots=True)
class MoveTo(Command):
    """Move one motor to an absolute position at a speed (trapezoidal)."""

    motor: str
    position: int
    speed: float
    name: ClassVar[str] = "move_to"

    def __post_init__(self) -> None:
        _check_motor(self.motor)


@dataclass(frozen=True, slots=True)
class Velocity(Command):
    """Run motors at a signed speed until stopped or at a limit."""

    motors: tuple[str, ...]
    speed: float
    name: ClassVar[str] = "velocity"

    def __post_init__(self) -> None:
        for m in self.motors:
            _check_motor(m)


@dataclass(frozen=True, slots=True)
class SyncPull(Command):
    """Move A-switch and A-pull together by ``steps`` at one angular velocity:
    the upper pair rises while keeping its clamping angle."""

    steps: int
    speed: float
    name: ClassVar[str] = "sync_pull"


@dataclass(frozen=True, slots=True)
class Stop(Command):
    """Stop the named motors (hold position)."""

    motors: tuple[str, ...] = MOTORS
    name: ClassVar[str] = "stop"

    def __post_init__(self) -> None:
        for m in self.motors:
            _check_motor(m)


@dataclass(frozen=True, slots=True)
class EmergencyStop(Command):
    """Stop everything at once and open the grippers."""

    name: ClassVar[str] = "estop"


@dataclass(frozen=True, slots=True)
class Home(Command):
    """Return every motor to its home (open, lowered) position."""

    speed: float
    name: ClassVar[str] = "home"


@dataclass(frozen=True, slots=True)
class Tare(Command):
    """Zero the force reading (only meaningful with nothing clamped)."""

    name: ClassVar[str] = "tare"


@dataclass(frozen=True, slots=True)
class SetCalibration(Command):
    """Set the device's raw -> newtons conversion: newtons = (raw -
    zero_counts) / counts_per_newton (the host's calibration of the gauge)."""

    counts_per_newton: float
    zero_counts: float
    name: ClassVar[str] = "set_calibration"


@dataclass(frozen=True, slots=True)
class SetRate(Command):
    """Set the force sample rate (10..2000 Hz) and motor status rate (1..200 Hz)."""

    force_hz: int
    status_hz: int = 100
    name: ClassVar[str] = "set_rate"


@dataclass(frozen=True, slots=True)
class GuardedClose(Command):
    """Protocol 2: close the named switch motors at ``speed`` until the
    device's force reaches ``force_n``; the device stops them dead, holds, and
    reports the force at the stop (a ``guard_done`` event)."""

    motors: tuple[str, ...]
    speed: float
    force_n: float
    name: ClassVar[str] = "guarded_close"

    def __post_init__(self) -> None:
        for m in self.motors:
            _check_motor(m)


@dataclass(frozen=True, slots=True)
class SetForceLimit(Command):
    """Protocol 2: the device's hard force limit; above it the device stops,
    opens the grippers and latches an ``overforce`` fault, whatever the host does."""

    limit_n: float
    name: ClassVar[str] = "set_force_limit"


@dataclass(frozen=True, slots=True)
class ClearFault(Command):
    """Protocol 2: clear the device's latched ``overforce`` fault."""

    name: ClassVar[str] = "clear_fault"


COMMAND_TYPES: dict[str, type[Command]] = {
    c.name: c for c in (MoveTo, Velocity, SyncPull, Stop, EmergencyStop, Home, Tare,
                        SetCalibration, SetRate, GuardedClose, SetForceLimit, ClearFault)
}


def command_from_dict(d: dict[str, Any]) -> Command:
    """Inverse of :meth:`Command.to_dict`."""
    cls = COMMAND_TYPES[d["name"]]
    kw = {}
    for f in dataclasses.fields(cls):
        v = d[f.name]
        kw[f.name] = tuple(v) if isinstance(v, list) else v
    return cls(**kw)


def _check_motor(m: str) -> None:
    if m not in MOTORS:
        raise ValueError(f"unknown motor {m!r}; the motors are {', '.join(MOTORS)}")
