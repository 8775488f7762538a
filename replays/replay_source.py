"""What a replay runs against: the log's inputs as an event source, and a
finger and a positioner that only accept commands (the outputs are compared
by :class:`~teapluck.replays.compare.Comparer`).
"""
from __future__ import annotations

from typing import Any, Iterator

from teapluck.drivers.finger import Finger
from teapluck.drivers.positioner import Positioner
from teapluck.replays.compare import AFTER, COMPARED, Comparer, Entry
from teapluck.replays.logs import LogMessage
from teapluck.runtime.core import Core
from teapluck.runtime.foxglove import VIEWER_TOPICS
from teapluck.vocab.commands import Command
from teapluck.vocab.events import Event, EventFormatError, Timeout, event_from_dict
from teapluck.vocab.source import EventSource, SourceExhausted
from teapluck.vocab.topics import DEFAULT_INPUT_TOPIC, IMAGE_TOPIC, INPUT_TOPICS, OUTPUT_TOPICS, SUMMARY_TOPIC

INPUT_TOPIC_SET = set(INPUT_TOPICS.values()) | {DEFAULT_INPUT_TOPIC}
KNOWN_TOPICS = INPUT_TOPIC_SET | set(OUTPUT_TOPICS.values()) | {IMAGE_TOPIC, SUMMARY_TOPIC, *VIEWER_TOPICS}
LOOKAHEAD = 20_000  # messages read past a divergence to find the log's next output


class ReplayFinger(Finger):
    """Accepts every command; the comparison happens on the recorded outputs."""

    def connect(self, sink: Any) -> None:
        pass

    def send(self, cmd: Command) -> None:
        pass

    def close(self) -> None:
        pass


class ReplayPositioner(Positioner):
    def move_to(self, x_mm: float, y_mm: float, t_ns: int) -> None:
        pass


class LogSource(EventSource):
    """Logged input events in logged order; logged outputs go to the comparer.

    ``core`` (set after the core is built) lets the source check the replayed
    machine's deadlines against the logged timeouts; ``strict_deadlines``
    also checks that no input comes after an armed deadline (virtual time)."""

    def __init__(self, messages: Iterator[LogMessage], comparer: Comparer,
                 strict_deadlines: bool = False) -> None:
        self._it = messages
        self._cmp = comparer
        self.core: Core | None = None
        self.strict = strict_deadlines
        self.inputs = 0
        self.problems: list[str] = []
        self.unknown_topics: dict[str, int] = {}

    def next_event(self, until_ns: int | None) -> Event | None:
        cmp = self._cmp
        if cmp.divergence is not None:
            if not cmp.divergence.after:
                self._read_after()
            raise SourceExhausted
        for m in self._it:
            if m.topic in INPUT_TOPIC_SET:
                d = m.data if isinstance(m.data, dict) else {}
                try:
                    ev: Event | None = event_from_dict(d)
                except EventFormatError as e:
                    ev = None
                    self.problems.append(f"input seq {d.get('seq', '?')} at t={d.get('t_ns', '?')} not replayed: {e}")
                if ev is not None:
                    self._check_deadlines(ev, until_ns)  # a missed deadline is the earliest difference
                cmp.boundary(d.get("seq"))
                if cmp.divergence is not None:
                    self._read_after(first=m)
                    raise SourceExhausted
                cmp.saw_input(str(d.get("kind", "?")), d)
                if ev is None:
                    continue
                self.inputs += 1
                return ev
            kind = COMPARED.get(m.topic)
            if kind is not None:
                cmp.expect(kind, m.data)
                if cmp.divergence is not None:
                    self._read_after()
                    raise SourceExhausted
            elif m.topic not in KNOWN_TOPICS:
                self.unknown_topics[m.topic] = self.unknown_topics.get(m.topic, 0) + 1
        raise SourceExhausted

    def _check_deadlines(self, ev: Event, until_ns: int | None) -> None:
        core = self.core
        if core is None:
            return
        if isinstance(ev, Timeout):
            due = core.deadlines.get(ev.name)
            if due != ev.t_ns:
                armed = "not armed" if due is None else f"armed for t={due / 1e9:.6f} s"
                self._cmp.diverge(f"the log has timeout {ev.name!r} at t={ev.t_ns / 1e9:.6f} s; in the "
                                  f"replay that deadline is {armed}", ("input", ev.to_dict()), None)
        elif self.strict and until_ns is not None and ev.t_ns > until_ns:
            name = min(core.deadlines, key=lambda k: (core.deadlines[k], k))
            self._cmp.diverge(f"the replayed machine's deadline {name!r} (t={until_ns / 1e9:.6f} s) passes "
                              f"before this input, but the log has no such timeout",
                              ("input", ev.to_dict()), ("input", Timeout(until_ns, name).to_dict()))

    def _read_after(self, first: LogMessage | None = None) -> None:
        """Collect the log entries after a divergence; when the log had no
        output where the replay made one, also find the log's next output
        (what it did instead), reading at most :data:`LOOKAHEAD` messages."""
        div = self._cmp.divergence
        assert div is not None
        want_next = div.expected is None and div.got is not None
        stream = _chain(first, self._it)
        for i, m in enumerate(stream):
            entry: Entry | None = None
            if m.topic in INPUT_TOPIC_SET and isinstance(m.data, dict):
                entry = ("in", str(m.data.get("kind", "?")), m.data)
            elif m.topic in COMPARED:
                entry = ("out", COMPARED[m.topic], m.data)
                if want_next:
                    div.expected, want_next = (entry[1], entry[2]), False
                    div.what += f"; the log's next output is at input seq {entry[2].get('seq')}"
                    if len(div.after) >= AFTER:
                        div.after.append(entry)
            if entry is not None and len(div.after) < AFTER:
                div.after.append(entry)
            if (len(div.after) >= AFTER and not want_next) or i >= LOOKAHEAD:
                break

    def drain(self) -> None:
        """Read the rest of the log after the replayed machine finished: its
        outputs are compared; further inputs mean the live machine went on."""
        if self._cmp.divergence is not None:
            return
        for m in self._it:
            if m.topic in INPUT_TOPIC_SET and isinstance(m.data, dict):
                self._cmp.boundary(m.data.get("seq"))
                if self._cmp.divergence is not None:
                    self._read_after(first=m)
                    return
                self._cmp.saw_input(str(m.data.get("kind", "?")), m.data)
                if not self._cmp.expected:
                    self._cmp.diverge("the replayed machine finished, but the log goes on with more inputs",
                                      ("input", m.data), None)
                    self._read_after()
                    return
            kind = COMPARED.get(m.topic)
            if kind is not None:
                self._cmp.expect(kind, m.data)
                if self._cmp.divergence is not None:
                    self._read_after()
                    return
            elif m.topic not in KNOWN_TOPICS:
                self.unknown_topics[m.topic] = self.unknown_topics.get(m.topic, 0) + 1

    def inject(self, ev: Event) -> None:  # a replay never makes its own inputs
        raise RuntimeError("replay source cannot take injected events")


def _chain(first: LogMessage | None, it: Iterator[LogMessage]) -> Iterator[LogMessage]:
    if first is not None:
        yield first
    yield from it
