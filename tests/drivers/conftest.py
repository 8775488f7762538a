"""Shared helpers for the driver tests: an event sink one can wait on."""
from __future__ import annotations

import threading
from typing import Callable

import pytest

from teapluck.vocab.events import Event


class Sink:
    """Collects events from driver threads; ``wait_for`` blocks on a
    condition (never a bare sleep) until a predicate over the events holds."""

    def __init__(self) -> None:
        self.events: list[Event] = []
        self.cond = threading.Condition()

    def __call__(self, ev: Event) -> None:
        with self.cond:
            self.events.append(ev)
            self.cond.notify_all()

    def of(self, cls: type) -> list:
        with self.cond:
            return [e for e in self.events if isinstance(e, cls)]

    def wait_for(self, pred: Callable[["Sink"], bool], timeout: float = 5.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: pred(self), timeout)

    def wait_count(self, cls: type, n: int, timeout: float = 5.0) -> bool:
        return self.wait_for(lambda s: sum(isinstance(e, cls) for e in s.events) >= n, timeout)


@pytest.fixture
def sink() -> Sink:
    return Sink()
