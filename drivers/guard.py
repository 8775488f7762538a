"""The device-side force loop of protocol version 2, over the physical model.

One implementation for every simulated device, so the emulated firmware
(:mod:`.emulator`) and the in-process simulated finger (:mod:`.sim`) stop the
same way, in the same ADC tick (``docs/protocol.md``, section 9):

* a **guarded close**: the masked switch motors close at a speed until the
  device's force reaches a target, then stop dead and hold; the move ends
  ``reached``, ``limit`` (jaws touching, nothing between them), ``stalled``
  or ``cancelled`` (another command, the force limit, the watchdog);
* a **hard force limit**: above it every motor stops at once, both pairs
  open and an ``overforce`` fault latches until cleared, whatever the host
  does.

:meth:`DeviceGuard.tick` runs once per ADC sample, after the sample was taken;
what happened comes back as :class:`GuardEnd` and :class:`Overforce` records
that the owner turns into wire frames (emulator) or events (simulated finger).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from teapluck.drivers.physics import A_SWITCH, B_SWITCH, FingerPhysics
from teapluck.drivers.protocol import DEFAULT_FORCE_LIMIT_N as DEFAULT_LIMIT_N
from teapluck.drivers.protocol import GUARD_MAX_SPEED
from teapluck.vocab.errors import DeviceError

GUARD_MOTORS = (A_SWITCH, B_SWITCH)


@dataclass(frozen=True)
class GuardEnd:
    """A guarded close ended on the sample (``raw``, ``newtons``)."""

    reason: str  # reached | limit | stalled | cancelled
    raw: int
    newtons: float
    positions: tuple[int, int, int]


@dataclass(frozen=True)
class Overforce:
    """The force limit tripped on ``newtons`` (limit ``limit_n``)."""

    newtons: float
    limit_n: float

    @property
    def message(self) -> str:
        return f"force {self.newtons:.2f} N > limit {self.limit_n:.2f} N"


class GuardError(DeviceError, ValueError):
    """A guarded close or limit the device refuses; ``code`` is the NAK's name."""

    def __init__(self, code: str, what: str) -> None:
        super().__init__(what)
        self.code = code


class DeviceGuard:
    """The guarded close and the force limit of one device (one owner, one thread)."""

    def __init__(self, physics: FingerPhysics, limit_n: float | None = DEFAULT_LIMIT_N) -> None:
        self.physics = physics
        self.limit_n = limit_n  # None: no limit (a version 1 session)
        self.latched = False  # an overforce fault is latched
        self.trips = 0
        self._motors: tuple[int, ...] = ()
        self._force_n = 0.0
        self._last = (0, 0.0)  # the last sample (raw, newtons)

    @property
    def active(self) -> bool:
        return bool(self._motors)

    def reset(self, limit_n: float | None) -> None:
        """A new session: no move, nothing latched, this limit."""
        self._motors, self.latched, self.limit_n = (), False, limit_n

    def set_limit(self, limit_n: float) -> None:
        if not (math.isfinite(limit_n) and limit_n > 0):
            raise GuardError("bad_value", f"force limit {limit_n} N: must be finite and > 0")
        self.limit_n = float(limit_n)

    def start(self, motors: tuple[int, ...], speed: float, force_n: float) -> GuardEnd | None:
        """Begin a guarded close; returns the end of a move it replaces
        (``cancelled``), if one was running. Raises :class:`GuardError`."""
        if not motors or any(m not in GUARD_MOTORS for m in motors):
            raise GuardError("bad_motor", f"guarded close of motors {motors}: only the switch motors close")
        if not (math.isfinite(speed) and math.isfinite(force_n)):
            raise GuardError("bad_value", "guarded close: speed and force must be finite")
        if not 0 < speed <= GUARD_MAX_SPEED + 1e-3:
            raise GuardError("speed_range", f"guarded close at {speed} steps/s: 0 < speed <= {GUARD_MAX_SPEED:g}")
        if force_n <= 0 or (self.limit_n is not None and force_n >= self.limit_n):
            raise GuardError("bad_value", f"guarded close to {force_n} N: must be > 0 and below the limit")
        if self.latched:
            raise GuardError("fault_latched", "guarded close: a fault is latched")
        ended = self.cancel()
        self._motors, self._force_n = tuple(sorted(set(motors))), float(force_n)
        for m in self._motors:
            self.physics.set_velocity(m, speed)
        return ended

    def cancel(self, motors: tuple[int, ...] | None = None) -> GuardEnd | None:
        """End a running move (``cancelled``) if ``motors`` (default: any)
        touches its motors; the caller then carries out its own command."""
        if not self._motors or (motors is not None and not set(motors) & set(self._motors)):
            return None
        return self._end("cancelled", *self._last, halt=False)

    def clear(self) -> bool:
        """CLEAR_FAULT: False while the force is still above the limit."""
        if self.latched and self.limit_n is not None and self._last[1] > self.limit_n:
            return False
        self.latched = False
        return True

    def tick(self, raw: int, newtons: float) -> list[GuardEnd | Overforce]:
        """One ADC sample, just taken: the limit first, then the guarded close."""
        self._last = (raw, newtons)
        out: list[GuardEnd | Overforce] = []
        lim = self.limit_n
        if lim is not None and not self.latched and newtons > lim:
            self.latched = True
            self.trips += 1
            self.physics.estop()
            out.append(Overforce(newtons, lim))
            if self._motors:
                out.append(self._end("cancelled", raw, newtons, halt=False))
            return out
        if self._motors:
            ms = self.physics.motors
            if newtons >= self._force_n:
                out.append(self._end("reached", raw, newtons))
            elif any(ms[m].limit for m in self._motors):
                out.append(self._end("limit", raw, newtons))
            elif any(ms[m].stalled for m in self._motors):
                out.append(self._end("stalled", raw, newtons))
        return out

    def _end(self, reason: str, raw: int, newtons: float, halt: bool = True) -> GuardEnd:
        motors, self._motors = self._motors, ()
        if halt:
            self.physics.halt(motors)
        pos = tuple(int(round(m.pos)) for m in self.physics.motors)
        return GuardEnd(reason, raw, newtons, pos)  # type: ignore[arg-type]
