"""Injected clocks.

The core never reads the system time itself: it is handed a clock. Live runs
use :class:`MonotonicClock`; simulation and replay use :class:`VirtualClock`,
whose time only moves when the driver of the run moves it. All times are
integer nanoseconds, as in MCAP.
"""
from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod


class Clock(ABC):
    """A source of integer-nanosecond time for the core and its drivers."""

    @abstractmethod
    def now_ns(self) -> int:
        """Current time in nanoseconds on this clock."""

    @property
    def is_virtual(self) -> bool:
        return False


class MonotonicClock(Clock):
    """Wall-paced monotonic time, zeroed when the clock is made.

    Zeroing keeps live and simulated logs on the same scale (a run starts at
    t=0); the wall-clock start is kept in :attr:`epoch_ns` for the log's
    metadata.
    """

    def __init__(self) -> None:
        self._t0 = time.monotonic_ns()
        self.epoch_ns = time.time_ns()

    def now_ns(self) -> int:
        return time.monotonic_ns() - self._t0


class VirtualClock(Clock):
    """Time that moves only when told to; never backwards.

    Thread-safe so that a paced simulation may read it from another thread.
    """

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)
        self._lock = threading.Lock()
        self.epoch_ns = 0

    @property
    def is_virtual(self) -> bool:
        return True

    def now_ns(self) -> int:
        return self._now

    def advance_to(self, t_ns: int) -> None:
        """Move to ``t_ns``; a time in the past is ignored (time is monotonic)."""
        with self._lock:
            if t_ns > self._now:
                self._now = int(t_ns)


def ms(value: float) -> int:
    """Milliseconds to integer nanoseconds."""
    return int(round(value * 1_000_000))


def s(value: float) -> int:
    """Seconds to integer nanoseconds."""
    return int(round(value * 1_000_000_000))
