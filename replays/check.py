"""Replay check: re-execute a log's inputs and compare every output.

The logged input events -- whatever kinds the runtime has
(:func:`teapluck.vocab.events.event_from_dict` decodes them; nothing here
lists them) -- are fed, in logged order, through a new core and the same
machine built from the logged configuration, against a :class:`ReplayFinger`
and :class:`ReplayPositioner` that only accept commands. Every output the
machine makes (every channel of ``OUTPUT_TOPICS`` except host I/O errors) is
compared with the logged one, in order, field by field.

Besides the outputs, the replay checks the core's deadlines against the log:
a logged timeout must be one the replayed machine armed, for the same
instant; and in a simulated (virtual-time) log, no logged input may come
after a deadline the replayed machine armed without the timeout having been
logged first (the replayed machine would have timed out). Live logs skip that
last check: a live core may dispatch an event stamped just after a deadline
before its own wait expires.

The first difference stops the replay and is reported with the log's inputs
and outputs around it and what the replay made instead.
"""
from __future__ import annotations

import dataclasses
import json
from collections import deque
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from teapluck.drivers.finger import Finger
from teapluck.drivers.positioner import Positioner
from teapluck.replays.logs import LogMessage, LogReader, open_log
from teapluck.runtime.config import Config
from teapluck.runtime.core import Core
from teapluck.runtime.foxglove import VIEWER_TOPICS
from teapluck.runtime.machine import Plucker
from teapluck.runtime.recorder import McapRecorder, Recorder
from teapluck.vocab.clock import ms
from teapluck.vocab.commands import Command
from teapluck.vocab.errors import ConfigError, LogError
from teapluck.vocab.events import Event, EventFormatError, Timeout, event_from_dict
from teapluck.vocab.source import EventSource, SourceExhausted
from teapluck.vocab.topics import DEFAULT_INPUT_TOPIC, IMAGE_TOPIC, INPUT_TOPICS, OUTPUT_TOPICS, SUMMARY_TOPIC

INPUT_TOPIC_SET = set(INPUT_TOPICS.values()) | {DEFAULT_INPUT_TOPIC}
NOT_COMPARED = {"error"}  # host I/O, not the machine
COMPARED = {v: k for k, v in OUTPUT_TOPICS.items() if k not in NOT_COMPARED}
KNOWN_TOPICS = INPUT_TOPIC_SET | set(OUTPUT_TOPICS.values()) | {IMAGE_TOPIC, SUMMARY_TOPIC, *VIEWER_TOPICS}
BEFORE, AFTER = 8, 6  # log entries shown around a divergence
LOOKAHEAD = 20_000  # messages read past a divergence to find the log's next output

Entry = tuple[str, str, dict]  # ("in" | "out", kind, data) as read from the log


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
    """Where the replay first differed from the log."""

    index: int  # outputs that matched before it
    what: str  # one-line headline
    expected: tuple[str, dict] | None
    got: tuple[str, dict] | None
    before: list[Entry] = field(default_factory=list)  # log entries up to and including it
    after: list[Entry] = field(default_factory=list)  # log entries following it
    replayed: list[tuple[str, dict]] = field(default_factory=list)  # what the replay made there

    def describe(self) -> str:
        ref = self.expected or self.got
        t = ref[1].get("t_ns", 0) / 1e9 if ref else 0.0
        seq = ref[1].get("seq") if ref else None
        lines = [f"first divergence at output #{self.index} (input seq {seq}, t={t:.6f} s): {self.what}",
                 f"  expected: {_fmt(self.expected)}", f"       got: {_fmt(self.got)}"]
        if self.before or self.after:
            lines.append("  the log around it (inputs and outputs, in order; >> where the difference shows):")
            for i, e in enumerate(self.before):
                mark = ">>" if i == len(self.before) - 1 else "  "
                lines.append(f"  {mark} {_entry(e)}")
            lines += [f"     {_entry(e)}" for e in self.after]
        if self.replayed:
            lines.append("  the replay made instead:")
            lines += [f"     out {_fmt(x)}" for x in self.replayed]
        return "\n".join(lines)


def _fmt(x: tuple[str, dict] | None) -> str:
    return "(nothing at this point)" if x is None else f"{x[0]} {_short(x[1])}"


def _short(d: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in d.items() if k not in ("target", "kind"))


def _entry(e: Entry) -> str:
    io, kind, d = e
    seq = f"#{d.get('seq')}" if io == "in" else ""
    body = ", ".join(f"{k}={v}" for k, v in d.items() if k not in ("seq", "t_ns", "kind", "target"))
    return f"{io:<3} {seq:>7} t={d.get('t_ns', 0) / 1e9:.6f} {kind}: {body}"


@dataclass
class CheckResult:
    path: Path
    ok: bool
    inputs: int = 0
    outputs: int = 0
    divergence: Divergence | None = None
    problems: list[str] = field(default_factory=list)
    exit_reason: str = ""
    attempts: int = 0
    error: str = ""
    parts: list[Path] = field(default_factory=list)  # the files checked as one run (a split log's parts)

    @property
    def status(self) -> str:
        """``OK``, ``DIVERGED``, ``LOST DATA`` (matched, but the log is not whole) or ``ERROR``."""
        if self.error:
            return "ERROR"
        if not self.ok:
            return "DIVERGED"
        return "LOST DATA" if self.problems else "OK"

    @property
    def passed(self) -> bool:
        return self.status == "OK"


class _Comparer(Recorder):
    """Receives the replayed outputs and compares them with the logged ones
    as both streams arrive."""

    def __init__(self) -> None:
        self.expected: deque[tuple[str, dict]] = deque()
        self.got: deque[tuple[str, dict]] = deque()
        self.matched = 0
        self.window: deque[Entry] = deque(maxlen=BEFORE)
        self.divergence: Divergence | None = None

    def input(self, seq: int, ev: Event) -> None:
        pass

    def output(self, kind: str, data: dict[str, Any]) -> None:
        if kind not in NOT_COMPARED and self.divergence is None:
            self.got.append((kind, data))
            self._compare()

    def expect(self, kind: str, data: dict[str, Any]) -> None:
        self.window.append(("out", kind, data))
        if self.divergence is None:
            self.expected.append((kind, data))
            self._compare()

    def saw_input(self, kind: str, data: dict[str, Any]) -> None:
        self.window.append(("in", kind, data))

    def diverge(self, what: str, expected: tuple[str, dict] | None, got: tuple[str, dict] | None) -> None:
        if self.divergence is None:
            self.divergence = Divergence(self.matched, what, expected, got, list(self.window),
                                         replayed=list(self.got)[:5])

    def boundary(self, next_seq: Any) -> None:
        """The log moves on to input ``next_seq``: every output of the inputs
        before it has been read from the log, and made by the replay."""
        if self.divergence is not None or not isinstance(next_seq, int):
            return
        self._compare()
        if self.divergence is None and self.got and self.got[0][1].get("seq", next_seq) < next_seq:
            self.diverge("the replay made an output the log does not have", None, self.got[0])
        elif self.divergence is None and self.expected and self.expected[0][1].get("seq", next_seq) < next_seq:
            self.diverge("the log has an output the replay did not make", self.expected[0], None)

    def _compare(self) -> None:
        while self.divergence is None and self.expected and self.got:
            e, g = self.expected[0], self.got[0]
            if e[0] != g[0] or _norm(e[1]) != _norm(g[1]):
                self.diverge(_headline(e, g), e, g)
                return
            self.expected.popleft()
            self.got.popleft()
            self.matched += 1

    def finish(self) -> None:
        self._compare()
        if self.divergence is None and self.expected:
            self.diverge("the log has an output the replay did not make", self.expected[0], None)
        elif self.divergence is None and self.got:
            self.diverge("the replay made an output the log does not have", None, self.got[0])


def _headline(e: tuple[str, dict], g: tuple[str, dict]) -> str:
    if e[0] != g[0]:
        return f"expected a {e[0]}, the replay made a {g[0]}"
    a, b = _norm(e[1]), _norm(g[1])
    keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return f"{e[0]} differs in {', '.join(keys)}"


def _norm(d: dict) -> Any:
    return json.loads(json.dumps(d))  # tuples -> lists, as in the log


class LogSource(EventSource):
    """Logged input events in logged order; logged outputs go to the comparer.

    ``core`` (set after the core is built) lets the source check the replayed
    machine's deadlines against the logged timeouts; ``strict_deadlines``
    also checks that no input comes after an armed deadline (virtual time)."""

    def __init__(self, messages: Iterator[LogMessage], comparer: _Comparer,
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


def load_config(meta: dict[str, Any], path: Path, overrides: dict[str, Any] | None = None,
                lenient: bool = False) -> tuple[Config, list[str]]:
    """The machine's configuration from a log's metadata. ``lenient`` (a log
    of a newer format) drops keys this version does not know, reporting them."""
    if "config" not in meta:
        raise LogError(f"{path}: no teapluck metadata (configuration) in this log")
    raw = meta["config"]
    notes: list[str] = []
    if lenient and isinstance(raw, dict):
        known = Config().to_dict()
        kept: dict[str, Any] = {}
        for sec, vals in raw.items():
            if sec not in known or not isinstance(vals, dict):
                notes.append(f"configuration section [{sec}] unknown to this version: ignored")
                continue
            kept[sec] = {k: v for k, v in vals.items() if k in known[sec]}
            notes += [f"configuration key {sec}.{k} unknown to this version: ignored"
                      for k in vals if k not in known[sec]]
        raw = kept
    try:
        cfg = Config.from_dict(raw, f"{path} metadata")
        if overrides:
            cfg.update(overrides, "override")
            cfg.check()
    except ConfigError as e:
        raise LogError(f"{e} -- the log's configuration does not fit this teapluck's; was it written by "
                       f"another version? (a golden log? regenerate them: python tests/golden/regenerate.py)") from e
    return cfg, notes


class ModelChanged(LogError):
    """The log's vision model is not the one this installation would rebuild."""


def check_model(meta: dict[str, Any], cfg: Config, path: Path) -> None:
    """Refuse (:class:`ModelChanged`, one line naming both) a log whose
    recorded vision model differs from the one its configuration builds here.
    A log that records none (older versions) is not refused."""
    # imported when a log records its model: OpenCV and the models load only then
    from teapluck.vision.stage import identity_of

    logged = meta.get("vision_model")
    if not isinstance(logged, dict) or "sha256" not in logged:
        return
    try:
        here = identity_of(cfg.vision)
    except Exception as e:  # a model file that is gone or unreadable here
        raise ModelChanged(f"{path}: the log ran vision model {_model(logged)}, which cannot be rebuilt here "
                           f"({e}); check anyway with --allow-model-change") from e
    if here["sha256"] != logged["sha256"]:
        raise ModelChanged(f"{path}: the log ran vision model {_model(logged)}, this teapluck would rebuild "
                           f"{_model(here)}; compare them with --what-if, or check anyway with "
                           f"--allow-model-change")


def _model(ident: dict[str, Any]) -> str:
    return f"{ident.get('name', '?')} ({ident.get('kind', '?')}, sha256 {str(ident.get('sha256', '?'))[:12]})"


def check_log(path: str | Path, config_overrides: dict[str, Any] | None = None, *,
              allow_model_change: bool = False) -> CheckResult:
    """Replay ``path`` and compare. Raises :class:`LogError` for a file that is
    not a teapluck log at all (or whose configuration cannot be rebuilt), and
    :class:`ModelChanged` when the log's vision model is not the one this
    installation builds from its configuration, unless ``allow_model_change``
    (the machine replays from the logged detections either way)."""
    reader = open_log(path)
    parts, part_problems = split_parts(Path(path), reader.metadata)
    readers = [reader] if parts == [Path(path)] else [open_log(p) for p in parts]
    reader = readers[0]
    meta = reader.metadata
    meta_problems = list(reader.problems) + part_problems
    cfg, notes = load_config(meta, parts[0], config_overrides, lenient=reader.newer_version)
    if not allow_model_change:
        check_model(meta, cfg, parts[0])
    cmp = _Comparer()
    source = LogSource(_parts_messages(readers), cmp, strict_deadlines=meta.get("mode") == "sim")
    core = Core(source, ReplayFinger(), ReplayPositioner(), cmp,
                stale_after_ns=ms(cfg.timeouts.sensor_stale_ms))
    source.core = core
    machine = Plucker(core, cfg)
    reason = core.run()
    source.drain()
    cmp.finish()
    read = [f"{r.path.name}: {p}" if len(readers) > 1 else p for r in readers for p in r.problems]
    problems = list(dict.fromkeys(meta_problems + read + notes + source.problems))
    problems += [f"{n} messages on {t}, a channel this version does not know, not checked"
                 for t, n in sorted(source.unknown_topics.items())]
    div = cmp.divergence
    last = readers[-1]
    if div is not None and div.expected is None and div.got is not None and last.problems \
            and not last.complete:
        # The log was cut: outputs the machine made after the cut were never
        # written. That is lost data (reported in problems), not a divergence.
        problems.append(f"{len(cmp.got)} replayed outputs beyond the end of the log not compared")
        cmp.divergence = None
    attempts = getattr(machine, "n_attempts", None)
    if attempts is None:
        attempts = len(getattr(machine, "attempts", []))
    if len(parts) > 1:
        reason += f" (the {len(parts)} parts of {parts[0].name}, checked as one run)"
    return CheckResult(Path(path), cmp.divergence is None, source.inputs, cmp.matched, cmp.divergence,
                       problems, reason, attempts, parts=parts)


def split_parts(path: Path, meta: dict[str, Any]) -> tuple[list[Path], list[str]]:
    """The files of the run ``path`` belongs to, in order (``[path]`` for a
    log that was not split), and what is missing. A split log's parts are
    one run: the machine's state runs on from part to part, so ``--check``
    replays them together, whichever part it is given."""
    if "part" not in meta:
        return [path], []
    first = meta.get("first_part")
    if not isinstance(first, str) or not first or Path(first).name != first:
        raise LogError(f"{path}: a part of a split log, but its metadata does not name the first part")
    head = path.with_name(first)
    if not head.is_file():
        raise LogError(f"{path}: part {meta.get('part')} of the split log {head}, which is missing: "
                       f"the parts are checked as one run from the first")
    parts, i = [head], 1
    while McapRecorder.part_path(head, i).is_file():
        parts.append(McapRecorder.part_path(head, i))
        i += 1
    problems = []
    later = sorted(head.parent.glob(f"{head.stem}.part*{head.suffix}"))
    if len(later) > len(parts) - 1:
        problems.append(f"part {i} of {head.name} is missing: the {len(later) - (len(parts) - 1)} part(s) "
                        f"after it were not checked")
    return parts, problems


def _parts_messages(readers: list[LogReader]) -> Iterator[LogMessage]:
    for r in readers:
        yield from r.messages()


def check_one(path: str | Path, allow_model_change: bool = False) -> CheckResult:
    """:func:`check_log` of one log as a result row: a log that cannot be
    read at all (or whose replay raises, or whose vision model changed) is
    an ``ERROR`` row, not an exception. Pure and picklable, so it runs on a
    cluster's workers as well as here."""
    try:
        return check_log(path, allow_model_change=allow_model_change)
    except LogError as e:
        return CheckResult(Path(path), False, error=str(e))
    except Exception as e:  # the replay itself broke: report it, go on with the next log
        return CheckResult(Path(path), False, error=f"{path}: the replay raised {type(e).__name__}: {e}")


def check_many(paths: list[Path], allow_model_change: bool = False,
               executor: Executor | None = None) -> Iterator[CheckResult]:
    """:func:`check_one` over many logs, in order, so one bad file does not
    hide the rest; a split log's parts are one run, reported once for each
    part given. With ``executor`` (a cluster's) the logs are checked there,
    all at once, and the rows are the same as here."""
    mapped = iter(executor.map(check_one, paths, [allow_model_change] * len(paths))) if executor else None
    covered: dict[Path, CheckResult] = {}  # a split log's parts, checked once as one run
    for p in paths:
        r = next(mapped) if mapped is not None else None
        done = covered.get(Path(p).resolve())
        if done is not None:
            yield dataclasses.replace(done, path=Path(p))
            continue
        r = r if r is not None else check_one(p, allow_model_change)
        if not r.error:
            covered.update({q.resolve(): r for q in r.parts})
        yield r


def summary_table(results: list[CheckResult]) -> str:
    """One row per log: status, inputs replayed, outputs matched, attempts, note."""
    rows = [("log", "result", "inputs", "outputs", "attempts", "note")]
    for r in results:
        note = r.error or (r.divergence.what if r.divergence else (r.problems[0] if r.problems else r.exit_reason))
        rows.append((r.path.name, r.status, str(r.inputs), str(r.outputs), str(r.attempts), note))
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    out = ["  ".join(c.ljust(w) if i in (0, 1) else c.rjust(w) for i, (c, w) in
                     enumerate(zip(row[:5], widths))) + "  " + row[5] for row in rows]
    out.insert(1, "-" * min(120, len(out[0]) + 10))
    bad = sum(not r.passed for r in results)
    out.append(f"{len(results)} logs: {len(results) - bad} OK, {bad} not"
               + (f" ({', '.join(f'{s} {n}' for s, n in _tally(results))})" if bad else ""))
    return "\n".join(out)


def _tally(results: list[CheckResult]) -> list[tuple[str, int]]:
    c: dict[str, int] = {}
    for r in results:
        if not r.passed:
            c[r.status] = c.get(r.status, 0) + 1
    return sorted(c.items())
