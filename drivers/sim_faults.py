"""Fault injection for the in-process simulated rig.

Faults in the world itself (slippery or weak stems, a stalled motor, a stuck
or drifting gauge, a positioner that misses) are parameters of the physical
model and are set where the rig is built (:func:`fault_params`). Faults of
the *link* (a disconnect, a sensor that stops reporting, a force spike) are
injected here by wrapping the rig's event source and finger, so the core sees
exactly what a real link would give it.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any

from teapluck.drivers.finger import Finger, FingerCommandError
from teapluck.drivers.physics import FingerParams, StemDistribution
from teapluck.vocab.commands import Command
from teapluck.vocab.events import Event, ForceSample, LinkLost, MotorStatus
from teapluck.vocab.source import EventSource

NS_PER_S = 1_000_000_000
LINK_FAULTS = ("overforce", "sensor_stale", "link_lost")


def fault_params(fault: str, at_s: float, params: FingerParams, stems: StemDistribution
                 ) -> tuple[FingerParams, StemDistribution, float]:
    """World-level faults: (finger params, stem distribution, grip tolerance mm)."""
    tol = 3.0
    if fault == "slip":
        stems = replace(stems, friction=(0.05, 0.08))
    elif fault == "crush":
        stems = replace(stems, crush_base=(0.5, 1.0))  # crush force ~ 2-5 N: below 4 N for thin stems
    elif fault == "stem_lost":
        tol = 0.0  # the positioner always misses: nothing between the jaws
    elif fault == "motor_stall":
        params = replace(params, stalled_motor="a_switch", stall_at_s=at_s)
    elif fault == "stuck_sensor":
        params = replace(params, stuck_sensor_at_s=at_s)
    elif fault == "offset_drift":
        params = replace(params, drift_counts_per_s=-40.0)  # reads ~0.2 N/s low
    return params, stems, tol


class FaultyLink:
    """Wraps a simulated source and finger with one link fault from ``at_s``.

    * ``overforce``: the gauge reads 10 N more for 5 ms;
    * ``sensor_stale``: force samples stop (motor status goes on);
    * ``link_lost``: one ``link_lost`` event, then silence from the finger and
      every command fails.
    """

    def __init__(self, fault: str, at_s: float) -> None:
        if fault not in LINK_FAULTS:
            raise ValueError(f"not a link fault: {fault!r}")
        self.fault = fault
        self.at_ns = int(round(at_s * NS_PER_S))
        self.down = False

    def source(self, inner: EventSource) -> EventSource:
        return _FaultySource(inner, self)

    def finger(self, inner: Finger) -> Finger:
        return _FaultyFinger(inner, self)


class _FaultySource(EventSource):
    def __init__(self, inner: EventSource, link: FaultyLink) -> None:
        self.inner, self.link = inner, link
        self._reported = False

    def __getattr__(self, name: str) -> Any:  # t_ns, interrupt, ... of the inner source
        return getattr(self.inner, name)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in ("inner", "link", "_reported"):
            object.__setattr__(self, name, value)
        else:
            setattr(self.inner, name, value)

    def inject(self, ev: Event) -> None:
        self.inner.inject(ev)

    def next_event(self, until_ns: int | None) -> Event | None:
        link = self.link
        while True:
            ev = self.inner.next_event(until_ns)
            if ev is None or ev.t_ns < link.at_ns:
                return ev
            f = link.fault
            if f == "overforce" and isinstance(ev, ForceSample) and ev.t_ns < link.at_ns + 5_000_000:
                return replace(ev, newtons=ev.newtons + 10.0, raw=ev.raw + 2000)
            if f == "sensor_stale" and isinstance(ev, ForceSample):
                continue
            if f == "link_lost":
                if not self._reported:
                    self._reported = True
                    link.down = True
                    return LinkLost(ev.t_ns, "simulated disconnect")
                if isinstance(ev, (ForceSample, MotorStatus)):
                    continue
            return ev


class _FaultyFinger(Finger):
    def __init__(self, inner: Finger, link: FaultyLink) -> None:
        super().__init__()
        self.inner, self.link = inner, link
        self.info = inner.info

    def connect(self, sink: Any) -> None:
        self.inner.connect(sink)

    def send(self, cmd: Command) -> None:
        if self.link.down:
            raise FingerCommandError(f"{cmd.name}: link is down")
        self.inner.send(cmd)

    def close(self) -> None:
        self.inner.close()
