"""Positioners: what carries the finger to a picking point.

The paper's rig has no arm yet, so the runtime talks to a positioner
interface: the simulated positioner travels at a set speed in the simulated
world; others (a manual positioner where the operator confirms placement, an
arm) implement the same two methods. Arrival is an event
(:class:`~teapluck.vocab.events.PositionerArrived`) delivered through the
core's event source, never a blocking call.
"""
from __future__ import annotations

from abc import ABC, abstractmethod


class Positioner(ABC):
    @abstractmethod
    def move_to(self, x_mm: float, y_mm: float, t_ns: int) -> None:
        """Start moving to (x, y) in positioner millimetres, as of ``t_ns``."""

    def close(self) -> None:
        """Stop and release. Idempotent."""
