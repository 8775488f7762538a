"""The event-source interface: where the core's events come from.

A live queue fed by driver threads, a simulation, a log being replayed: each
is an :class:`EventSource`, so the core cannot tell them apart.
"""
from __future__ import annotations

from abc import ABC, abstractmethod

from teapluck.vocab.events import Event


class SourceExhausted(Exception):
    """The event source has nothing more to give (end of a log). A signal
    to the core's loop, like ``StopIteration``, not an error."""


class EventSource(ABC):
    """Where the core's events come from: a live queue, a simulation, a log."""

    @abstractmethod
    def next_event(self, until_ns: int | None) -> Event | None:
        """The next event, or None when ``until_ns`` (the next deadline) comes
        first. Raises :class:`SourceExhausted` when there will be no more."""

    def inject(self, ev: Event) -> None:
        """Queue an event made by the host itself (a failed write becomes a
        ``link_lost``); it is dispatched and logged like any other input."""
        raise NotImplementedError

    def close(self) -> None:
        """Release whatever the source holds. Idempotent."""
