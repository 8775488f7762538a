"""The live status line: what a person at the rig wants to see at a glance.

Formatting only; the CLI decides where and how often to show it. Reading the
core's state from another thread is fine here: the values are plain
attributes, and a status line that is one event stale does no harm.
"""
from __future__ import annotations

from typing import Any


def status_line(core: Any, machine: Any, plucks: int, finger: Any = None, camera: Any = None) -> str:
    f = core.last_force.newtons if core.last_force is not None else float("nan")
    n = machine.n_attempts
    ok = machine.counts.get("success", 0)
    rate = f"{100.0 * ok / n:.0f}%" if n else "-"
    parts = [f"{machine.state:<20}", f"F={f:6.2f} N", f"attempt {min(n + 1, plucks)}/{plucks}",
             f"success {ok}/{n} ({rate})", f"t={core.now_ns / 1e9:8.2f} s"]
    drops = []
    if camera is not None and getattr(camera, "dropped", 0):
        drops.append(f"frames {camera.dropped}")
    if finger is not None:
        c: dict[str, int] = finger.counters()
        gaps = c.get("seq_gaps", 0) + c.get("frames_missed", 0)
        if gaps:
            drops.append(f"samples {gaps}")
        if c.get("crc_errors"):
            drops.append(f"crc {c['crc_errors']}")
    parts.append("dropped: " + (", ".join(drops) if drops else "none"))
    return "  ".join(parts)
