"""The core: one thread dispatching events in order, timeouts from the
injected clock's deadlines, detectors that raise machine events on
crossings, and every boundary recorded. Driven with a scripted source and a
machine that writes down what it is told."""
from __future__ import annotations

from typing import Any

import pytest

from teapluck.drivers.finger import FingerError
from teapluck.runtime.core import Core
from teapluck.runtime.detectors import RisingThreshold
from teapluck.runtime.recorder import MemoryRecorder
from teapluck.vocab.commands import Stop
from teapluck.vocab.events import Event, ForceSample, LinkLost, Start, StopRequest, Timeout
from teapluck.vocab.source import EventSource, SourceExhausted


class ScriptSource(EventSource):
    """Events in order; a deadline before the next event comes back as None,
    as a live queue's would (the clock reached it first)."""

    def __init__(self, events: list[Event]) -> None:
        self.events = list(events)
        self.injected: list[Event] = []

    def next_event(self, until_ns: int | None) -> Event | None:
        if self.injected:
            return self.injected.pop(0)
        if not self.events:
            if until_ns is not None:
                return None
            raise SourceExhausted
        if until_ns is not None and until_ns < self.events[0].t_ns:
            return None
        return self.events.pop(0)

    def inject(self, ev: Event) -> None:
        self.injected.append(ev)


class Notebook:
    """A machine that records its calls and can ask the core for things."""

    def __init__(self, core: Core, on_start: Any = None) -> None:
        self.core, self.calls, self.on_start = core, [], on_start

    def on_event(self, ev: Event) -> None:
        self.calls.append(("event", type(ev).__name__, ev.t_ns))
        if isinstance(ev, Start) and self.on_start:
            self.on_start(self.core)
        if isinstance(ev, StopRequest):
            self.core.finish("stopped")

    def on_timeout(self, name: str) -> None:
        self.calls.append(("timeout", name, self.core.now_ns))

    def on_detector(self, name: str, trigger: str) -> None:
        self.calls.append(("detector", trigger, self.core.now_ns))


class Finger:
    def __init__(self, fail: bool = False) -> None:
        self.sent, self.fail = [], fail

    def send(self, cmd: Any) -> None:
        if self.fail:
            raise FingerError("port gone")
        self.sent.append(cmd)


class Positioner:
    def move_to(self, x: float, y: float, t_ns: int) -> None:
        pass


def _core(events: list[Event], on_start: Any = None, finger: Finger | None = None
          ) -> tuple[Core, Notebook, MemoryRecorder, ScriptSource]:
    src, rec = ScriptSource(events), MemoryRecorder(keep_inputs=True)
    core = Core(src, finger or Finger(), Positioner(), rec)
    m = Notebook(core, on_start)
    core.attach(m)
    return core, m, rec, src


def _force(t_ns: int, n: float) -> ForceSample:
    return ForceSample(t_ns, device_us=t_ns // 1000, raw=int(n * 100) if abs(n) < 1e6 else 0, newtons=n)


def test_events_are_dispatched_and_recorded_in_order() -> None:
    evs = [Start(0), _force(10, 0.1), _force(20, 0.2), StopRequest(30, "test")]
    core, m, rec, _ = _core(evs)
    assert core.run() == "stopped"
    assert [seq for seq, _ in rec.inputs] == [1, 2, 3, 4]
    assert [ev for _, ev in rec.inputs] == evs
    # force samples go to detectors, not to the machine; everything else does
    assert m.calls == [("event", "Start", 0), ("event", "StopRequest", 30)]
    assert core.last_force == evs[2]


def test_a_timeout_fires_at_its_deadline_from_the_clock_not_a_timer() -> None:
    core, m, rec, _ = _core([Start(0), _force(100, 0.0), _force(900, 0.0), StopRequest(1000, "t")],
                            on_start=lambda c: c.arm_timeout("clamp", 500))
    core.run()
    assert ("timeout", "clamp", 500) in m.calls
    # the timeout is an input of the log, stamped at its deadline, between the events around it
    kinds = [(type(ev).__name__, ev.t_ns) for _, ev in rec.inputs]
    assert kinds == [("Start", 0), ("ForceSample", 100), ("Timeout", 500), ("ForceSample", 900),
                     ("StopRequest", 1000)]


def test_a_cancelled_or_rearmed_timeout_does_not_fire_early() -> None:
    def arm(c: Core) -> None:
        c.arm_timeout("a", 300)
        c.arm_timeout("b", 200)
        c.cancel_timeout("b")

    core, m, _, _ = _core([Start(0), StopRequest(1000, "t")], on_start=arm)
    core.run()
    assert [c for c in m.calls if c[0] == "timeout"] == [("timeout", "a", 300)]
    # a stale Timeout event (deadline moved or gone) is recorded but not given to the machine
    core2, m2, _, _ = _core([Start(0), Timeout(50, "nothing-armed"), StopRequest(60, "t")])
    core2.run()
    assert not [c for c in m2.calls if c[0] == "timeout"]


def test_a_detector_raises_its_trigger_once_on_the_crossing() -> None:
    evs = [Start(0)] + [_force(10 * k, 0.5 * k) for k in range(1, 12)] + [StopRequest(200, "t")]
    core, m, rec, _ = _core(evs, on_start=lambda c: c.arm_detector("clamp", RisingThreshold("clamped", 4.0)))
    core.run()
    fired = [c for c in m.calls if c[0] == "detector"]
    assert fired == [("detector", "clamped", 80)]  # the first sample at or above 4 N, once
    det = [d for k, d in rec.outputs if k == "detector"]
    assert det == [{"seq": 9, "t_ns": 80, "detector": "clamp", "trigger": "clamped", "value": 4.0}]
    assert "clamp" not in core.detectors


def test_a_command_that_cannot_be_sent_becomes_a_link_lost_input() -> None:
    core, m, rec, _ = _core([Start(0), StopRequest(100, "t")],
                            on_start=lambda c: c.command(Stop()), finger=Finger(fail=True))
    core.run()
    assert [k for k, _ in rec.outputs[:2]] == ["command", "error"]
    assert ("event", "LinkLost", 0) in m.calls
    assert any(isinstance(ev, LinkLost) for _, ev in rec.inputs)


def test_the_end_of_the_input_ends_the_run() -> None:
    core, _, _, _ = _core([Start(0)])
    assert core.run() == "end of input"


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_a_non_finite_force_goes_to_the_machine_never_to_the_detectors(value: float) -> None:
    evs = [Start(0), _force(10, value), StopRequest(20, "t")]
    core, m, _, _ = _core(evs, on_start=lambda c: c.arm_detector("clamp", RisingThreshold("clamped", 4.0)))
    core.run()
    assert ("event", "ForceSample", 10) in m.calls
    assert not [c for c in m.calls if c[0] == "detector"] and core.last_force is None
