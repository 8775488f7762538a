"""Small detectors on fast signals.

The force sensor runs at 1 kHz; paying the state machine (~50 us an event,
~130 us a transition) for every sample would be waste. The machine instead
arms a detector on entering a phase; the core feeds it every sample and the
detector raises one machine trigger when its condition is met, then is
disarmed. Detectors are plain objects with a constant-time ``update``.
"""
from __future__ import annotations

from abc import ABC, abstractmethod

from teapluck.vocab.events import MOTORS, Event, ForceSample, MotorStatus


class Detector(ABC):
    """Raise ``trigger`` once when the condition holds on an input event."""

    watches: type[Event] = ForceSample

    def __init__(self, trigger: str) -> None:
        self.trigger = trigger
        self.value: float = 0.0

    @abstractmethod
    def update(self, ev: Event) -> bool:
        """Feed one event of type :attr:`watches`; True when it fires."""


class RisingThreshold(Detector):
    """Fires on the first sample with force >= ``level`` (the 4 N clamp stop)."""

    def __init__(self, trigger: str, level: float) -> None:
        super().__init__(trigger)
        self.level = level

    def update(self, ev: Event) -> bool:
        f = ev.newtons  # type: ignore[attr-defined]
        if f >= self.level:
            self.value = f
            return True
        return False


class SettledBelow(Detector):
    """Fires once |force| <= ``level`` for ``count`` consecutive samples, so a
    single noisy sample does not declare the grippers released."""

    def __init__(self, trigger: str, level: float, count: int) -> None:
        super().__init__(trigger)
        self.level, self.count, self._run = level, count, 0

    def update(self, ev: Event) -> bool:
        f = ev.newtons  # type: ignore[attr-defined]
        self._run = self._run + 1 if abs(f) <= self.level else 0
        if self._run >= self.count:
            self.value = f
            return True
        return False


class DropFromPeak(Detector):
    """Fires when the force has lost most of its rise since arming.

    While the upper pair pulls, the gauge sees part of the stem's tension on
    top of the clamping force. When the shoot separates the tension vanishes
    and the force falls back to the clamping level; when the jaws merely slip,
    kinetic friction keeps most of the tension and the force stays up. So the
    detector fires once the rise above the level at arming (``base``) has
    shrunk to ``keep_fraction`` of its peak, the peak rise being at least
    ``min_rise``. A short moving average (``window`` samples) keeps sensor
    noise from firing it.
    """

    def __init__(self, trigger: str, keep_fraction: float, min_rise: float, window: int = 5) -> None:
        super().__init__(trigger)
        self.keep_fraction, self.min_rise, self.window = keep_fraction, min_rise, window
        self._buf: list[float] = []
        self._sum = 0.0
        self.base: float | None = None
        self.peak = float("-inf")

    def update(self, ev: Event) -> bool:
        f = ev.newtons  # type: ignore[attr-defined]
        self._buf.append(f)
        self._sum += f
        if len(self._buf) > self.window:
            self._sum -= self._buf.pop(0)
        if len(self._buf) < self.window:
            return False
        avg = self._sum / self.window
        if self.base is None:
            self.base = avg
        self.peak = max(self.peak, avg)
        rise = self.peak - self.base
        if rise >= self.min_rise and avg - self.base <= self.keep_fraction * rise:
            self.value = avg
            return True
        return False


class MotorsAt(Detector):
    """Fires when the named motors are at their positions (± tol) and at rest."""

    watches = MotorStatus

    def __init__(self, trigger: str, positions: dict[str, int], tol: int = 2) -> None:
        super().__init__(trigger)
        self.positions, self.tol = dict(positions), tol
        self._idx = {m: MOTORS.index(m) for m in positions}

    def update(self, ev: Event) -> bool:
        ms = ev.motors  # type: ignore[attr-defined]
        for m, want in self.positions.items():
            st = ms[self._idx[m]]
            if st.moving or abs(st.position - want) > self.tol:
                return False
        return True


class MotorFlag(Detector):
    """Fires when any of the named motors reports ``flag`` (stalled, limit)."""

    watches = MotorStatus

    def __init__(self, trigger: str, motors: tuple[str, ...], flag: str) -> None:
        super().__init__(trigger)
        self.flag = flag
        self._idx = [MOTORS.index(m) for m in motors]

    def update(self, ev: Event) -> bool:
        ms = ev.motors  # type: ignore[attr-defined]
        return any(getattr(ms[i], self.flag) for i in self._idx)


class FrozenRaw(Detector):
    """Fires when the raw ADC reading has repeated the same count for at least
    ``window_ns`` of sample time (and ``min_samples`` samples): a stuck sensor.

    A live strain-gauge chain always carries a few counts of noise, so one raw
    value held for tens of milliseconds means the ADC, the amplifier or the
    firmware's sample path has frozen -- while the jaws close on a stem the
    force would otherwise read constant and the clamp would push on blind.
    """

    def __init__(self, trigger: str, window_ns: int, min_samples: int = 10) -> None:
        super().__init__(trigger)
        self.window_ns, self.min_samples = window_ns, min_samples
        self._raw: int | None = None
        self._since = 0
        self._n = 0

    def update(self, ev: Event) -> bool:
        raw = ev.raw  # type: ignore[attr-defined]
        if raw != self._raw:
            self._raw, self._since, self._n = raw, ev.t_ns, 1
            return False
        self._n += 1
        if self._n >= self.min_samples and ev.t_ns - self._since >= self.window_ns:
            self.value = float(raw)
            return True
        return False

    @property
    def samples(self) -> int:
        """How many samples in a row have read the current raw value."""
        return self._n
