"""The replay's comparer: the replayed outputs against the logged ones, as
both streams arrive, and the first :class:`Divergence` between them with the
log around it (what ``teapluck-replay --check`` prints).
"""
from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from teapluck.runtime.recorder import Recorder
from teapluck.vocab.events import Event
from teapluck.vocab.topics import OUTPUT_TOPICS

NOT_COMPARED = {"error"}  # host I/O, not the machine
COMPARED = {v: k for k, v in OUTPUT_TOPICS.items() if k not in NOT_COMPARED}
"""Compared channel -> output kind."""
BEFORE, AFTER = 8, 6  # log entries shown around a divergence

Entry = tuple[str, str, dict]  # ("in" | "out", kind, data) as read from the log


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


class Comparer(Recorder):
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
