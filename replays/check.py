"""Replay check: re-execute a log's inputs and compare every output.

The logged input events (force samples, motor status, detections, timeouts,
operator and link events) are fed, in logged order, through a new core and
the same machine built from the logged configuration, against a
:class:`ReplayFinger` and :class:`ReplayPositioner` that do nothing but
accept commands. Every output the machine makes (transition, command,
detector firing, positioner move, attempt outcome) is compared with the
logged one, in order. Host I/O errors (``/core/error``) are not compared:
they describe the link, not the machine.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from teapluck.drivers.finger import Command, Finger
from teapluck.drivers.positioner import Positioner
from teapluck.runtime.config import Config, ConfigError
from teapluck.runtime.core import Core, EventSource, SourceExhausted
from teapluck.runtime.events import Event, EventFormatError, event_from_dict
from teapluck.runtime.machine import Plucker
from teapluck.runtime.recorder import INPUT_TOPICS, DEFAULT_INPUT_TOPIC, OUTPUT_TOPICS, Recorder
from teapluck.replays.logfile import LogError, LogReader

INPUT_TOPIC_SET = set(INPUT_TOPICS.values()) | {DEFAULT_INPUT_TOPIC}
COMPARED = {v: k for k, v in OUTPUT_TOPICS.items() if k != "error"}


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


@dataclass
class Divergence:
    index: int  # position in the output stream
    expected: tuple[str, dict] | None
    got: tuple[str, dict] | None
    context: list[tuple[str, dict]] = field(default_factory=list)

    def describe(self) -> str:
        def fmt(x: tuple[str, dict] | None) -> str:
            return "(nothing)" if x is None else f"{x[0]} {_short(x[1])}"
        ref = self.expected or self.got
        t = ref[1].get("t_ns", 0) / 1e9 if ref else 0.0
        seq = ref[1].get("seq") if ref else None
        lines = [f"first divergence at output #{self.index} (input seq {seq}, t={t:.6f} s)",
                 f"  expected: {fmt(self.expected)}", f"       got: {fmt(self.got)}"]
        if self.context:
            lines.append("  preceding outputs (matched):")
            lines += [f"    {k} {_short(d)}" for k, d in self.context]
        return "\n".join(lines)


def _short(d: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in d.items() if k != "target")


@dataclass
class CheckResult:
    path: Path
    ok: bool
    inputs: int = 0
    outputs: int = 0
    divergence: Divergence | None = None
    problems: list[str] = field(default_factory=list)
    exit_reason: str = ""


class _Comparer(Recorder):
    """Receives the replayed outputs and compares them with the logged ones
    as both streams arrive."""

    def __init__(self) -> None:
        self.expected: deque[tuple[str, dict]] = deque()
        self.got: deque[tuple[str, dict]] = deque()
        self.matched = 0
        self.recent: deque[tuple[str, dict]] = deque(maxlen=5)
        self.divergence: Divergence | None = None

    def input(self, seq: int, ev: Event) -> None:
        pass

    def output(self, kind: str, data: dict[str, Any]) -> None:
        if kind != "error":
            self.got.append((kind, data))
            self._compare()

    def expect(self, kind: str, data: dict[str, Any]) -> None:
        self.expected.append((kind, data))
        self._compare()

    def _compare(self) -> None:
        while self.divergence is None and self.expected and self.got:
            e, g = self.expected.popleft(), self.got.popleft()
            if e[0] != g[0] or _norm(e[1]) != _norm(g[1]):
                self.divergence = Divergence(self.matched, e, g, list(self.recent))
                return
            self.matched += 1
            self.recent.append(e)

    def finish(self) -> None:
        self._compare()
        if self.divergence is None and (self.expected or self.got):
            self.divergence = Divergence(self.matched, self.expected[0] if self.expected else None,
                                         self.got[0] if self.got else None, list(self.recent))


def _norm(d: dict) -> Any:
    import json
    return json.loads(json.dumps(d))  # tuples -> lists, as in the log


class LogSource(EventSource):
    """Logged input events in logged order; logged outputs go to ``sink``."""

    def __init__(self, messages: Iterator[Any], comparer: _Comparer) -> None:
        self._it = messages
        self._cmp = comparer
        self.inputs = 0
        self.problems: list[str] = []

    def next_event(self, until_ns: int | None) -> Event | None:
        for m in self._it:
            if m.topic in INPUT_TOPIC_SET:
                try:
                    ev = event_from_dict(m.data)
                except EventFormatError as e:
                    self.problems.append(f"input at t={m.log_time} unreadable: {e}")
                    continue
                self.inputs += 1
                return ev
            kind = COMPARED.get(m.topic)
            if kind is not None:
                self._cmp.expect(kind, m.data)
        raise SourceExhausted

    def drain(self) -> None:
        """Read the rest of the log's outputs (after the machine finished)."""
        for m in self._it:
            kind = COMPARED.get(m.topic)
            if kind is not None:
                self._cmp.expect(kind, m.data)

    def inject(self, ev: Event) -> None:  # a replay never makes its own inputs
        raise RuntimeError("replay source cannot take injected events")


def check_log(path: str | Path, config_overrides: dict[str, Any] | None = None) -> CheckResult:
    """Replay ``path`` and compare. Raises :class:`LogError` for a file that is
    not a teapluck log at all."""
    reader = LogReader(path)
    meta = reader.read_metadata()
    if "config" not in meta:
        raise LogError(f"{path}: no teapluck metadata (configuration) in this log")
    try:
        cfg = Config.from_dict(meta["config"], f"{path} metadata")
        if config_overrides:
            cfg.update(config_overrides, "override")
            cfg.check()
    except ConfigError as e:
        raise LogError(str(e)) from e
    from teapluck.runtime.clock import ms

    cmp = _Comparer()
    source = LogSource(reader.messages(), cmp)
    core = Core(source, ReplayFinger(), ReplayPositioner(), cmp,
                stale_after_ns=ms(cfg.timeouts.sensor_stale_ms))
    Plucker(core, cfg)
    reason = core.run()
    source.drain()
    cmp.finish()
    problems = list(reader.problems) + source.problems
    div = cmp.divergence
    if div is not None and div.expected is None and reader.problems:
        # The log was cut: outputs the machine made after the cut were never
        # written. That is lost data (reported in problems), not a divergence.
        problems.append(f"{len(cmp.got) + 1} replayed outputs beyond the end of the log not compared")
        cmp.divergence = None
    ok = cmp.divergence is None
    return CheckResult(Path(path), ok, source.inputs, cmp.matched, cmp.divergence, problems, reason)
