"""``--summary``: what a run (or many) achieved, from the log alone.

Outcomes come from ``/machine/attempt`` (laid out as the paper's Table 5,
plus whatever other outcomes the log has), time per state from
``/machine/transition`` (the time between entering a state and leaving it;
internal transitions do not leave), and attempts per minute over the run's
span. Only JSON channels are decoded (camera frames are skipped unread), and
the log is streamed, so any length summarises in constant memory.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teapluck.replays.logs import Progress, open_log
from teapluck.runtime.machine import PHASES

ATTEMPT, TRANSITION, SUMMARY = "/machine/attempt", "/machine/transition", "/run/summary"
TABLE5 = (("clamp_broken", "clips broken"), ("slipping", "slipping"), ("incomplete", "incomplete"),
          ("success", "successful"))
"""Table 5's columns in the paper's order (outcome key, column title)."""


@dataclass
class LogSummary:
    """One log's (or several logs' pooled) outcomes and timings."""

    name: str
    logs: int = 1
    attempts: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    duration_s: float = 0.0
    phase_s: dict[str, list[float]] = field(default_factory=dict)  # state -> durations
    exit_reason: str = ""
    problems: list[str] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return self.counts.get("success", 0) / self.attempts if self.attempts else 0.0

    @property
    def attempts_per_min(self) -> float:
        return self.attempts / (self.duration_s / 60.0) if self.duration_s > 0 else 0.0

    def phase_stats(self) -> dict[str, dict[str, float]]:
        """p50/p90/mean/total seconds and count per state, in first-entered order."""
        out: dict[str, dict[str, float]] = {}
        for k, v in self.phase_s.items():
            a = np.asarray(v, np.float64)
            out[k] = {"n": int(a.size), "p50": float(np.percentile(a, 50)),
                      "p90": float(np.percentile(a, 90)), "mean": float(a.mean()),
                      "total": float(a.sum())}
        return out

    def to_json(self) -> dict[str, Any]:
        return {"log": self.name, "logs": self.logs, "attempts": self.attempts,
                "counts": dict(self.counts), "success_rate": self.success_rate,
                "duration_s": self.duration_s, "attempts_per_min": self.attempts_per_min,
                "phases": self.phase_stats(), "exit_reason": self.exit_reason,
                "problems": list(self.problems)}


def summarize_log(path: str | Path, progress: Progress | None = None) -> LogSummary:
    """Stream one log's attempts and transitions. Raises
    :class:`~teapluck.replays.logs.LogError` for a file that is not a log."""
    reader = open_log(path)
    s = LogSummary(Path(path).name)
    state, since = None, 0
    first, last = None, 0
    end_t = None
    for m in reader.messages({ATTEMPT, TRANSITION, SUMMARY}, progress=progress):
        if first is None:
            first = m.log_time
        last = max(last, m.log_time)
        d = m.data
        if m.topic == TRANSITION:
            if d.get("internal"):
                continue
            src = d.get("source", state)
            if src is not None:
                s.phase_s.setdefault(str(src), []).append((d["t_ns"] - since) / 1e9)
            state, since = d.get("dest"), d["t_ns"]
        elif m.topic == ATTEMPT:
            s.attempts += 1
            o = str(d.get("outcome", "unknown"))
            s.counts[o] = s.counts.get(o, 0) + 1
        elif m.topic == SUMMARY:
            s.exit_reason = str(d.get("exit_reason", ""))
            end_t = d.get("t_ns")
    start = 0 if first is None else min(first, 0)
    s.duration_s = max(0, (end_t if end_t is not None else last) - start) / 1e9
    s.problems = list(reader.problems)
    return s


def pooled(summaries: list[LogSummary]) -> LogSummary:
    """All logs as one: counts added, durations added, phase times pooled."""
    tot = LogSummary(f"all ({len(summaries)} logs)", logs=len(summaries))
    for s in summaries:
        tot.attempts += s.attempts
        tot.duration_s += s.duration_s
        for k, n in s.counts.items():
            tot.counts[k] = tot.counts.get(k, 0) + n
        for k, v in s.phase_s.items():
            tot.phase_s.setdefault(k, []).extend(v)
        tot.problems += [f"{s.name}: {p}" for p in s.problems]
    return tot


def format_summary(summaries: list[LogSummary]) -> str:
    """Table 5 (one row per log, and a pooled row for several), the other
    outcomes, then time per state (p50/p90) pooled over the logs."""
    rows = list(summaries) + ([pooled(summaries)] if len(summaries) > 1 else [])
    total = rows[-1]
    names = [r.name for r in rows]
    w = max(8, *(len(n) for n in names))
    head = (f"{'Table 5':<{w}} | sample size | " + " | ".join(t for _, t in TABLE5)
            + " | success rate | attempts/min")
    out = [head, "-" * len(head)]
    for r in rows:
        cells = " | ".join(f"{r.counts.get(k, 0):>{len(t)}}" for k, t in TABLE5)
        out.append(f"{r.name:<{w}} | {r.attempts:>11} | {cells} | {100 * r.success_rate:>11.1f}% | "
                   f"{r.attempts_per_min:>12.2f}")
    others = {k: n for k, n in total.counts.items() if k not in dict(TABLE5) and n}
    if others:
        out.append("also: " + ", ".join(f"{k.replace('_', ' ')}: {n}" for k, n in sorted(others.items())))
    out.append(f"run time {total.duration_s:.1f} s over {total.logs} log(s)")
    stats = total.phase_stats()
    if stats:
        out += ["", f"{'time per state (s)':<22} {'p50':>9} {'p90':>9} {'n':>6}"]
        for k in _ordered(stats):
            st = stats[k]
            out.append(f"  {k:<20} {st['p50']:>9.3f} {st['p90']:>9.3f} {st['n']:>6}")
    return "\n".join(out)


def _ordered(stats: dict[str, Any]) -> list[str]:
    order = {f"cycle_{p}": i for i, p in enumerate(PHASES)}
    return sorted(stats, key=lambda k: (order.get(k, len(order)), list(stats).index(k)))


def summary_json(summaries: list[LogSummary]) -> dict[str, Any]:
    """For scripts: every log, and the pooled total."""
    return {"logs": [s.to_json() for s in summaries], "total": pooled(summaries).to_json()}
