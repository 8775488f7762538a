"""The finger interface and its errors.

The commands a finger takes are the vocabulary's
(:mod:`teapluck.vocab.commands`); its real driver is
:mod:`.serial_finger`, its fakes :mod:`.sim` and the firmware emulator.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Callable

from teapluck.vocab.commands import Command
from teapluck.vocab.errors import DeviceError, LinkError
from teapluck.vocab.events import Event


class FingerError(DeviceError):
    """Base of every finger driver error."""


class FingerConnectError(FingerError, LinkError):
    """The finger could not be reached or did not answer as expected."""


class FingerCommandError(FingerError):
    """A command was refused or could not be sent."""


EventSink = Callable[[Event], None]


class Finger(ABC):
    """A plucking finger: takes commands, produces force and motor events.

    Lifecycle: ``connect(sink)`` starts the flow of events into ``sink`` (live
    drivers call it from their reader thread); ``send(cmd)`` commands the
    motors; ``close()`` stops the motors, opens the grippers and releases the
    device. ``close`` is idempotent and safe to call from any state; the
    context manager calls it.
    """

    info: dict[str, Any]

    def __init__(self) -> None:
        self.info = {}

    @abstractmethod
    def connect(self, sink: EventSink) -> None:
        """Open the device and start delivering events to ``sink``."""

    @abstractmethod
    def send(self, cmd: Command) -> None:
        """Send one command. Raises :class:`FingerCommandError` on failure."""

    @abstractmethod
    def close(self) -> None:
        """Make safe (stop, open) and release. Idempotent."""

    def counters(self) -> dict[str, int]:
        """Link health counters (CRC errors, sequence gaps, ...)."""
        return {}

    def __enter__(self) -> "Finger":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
