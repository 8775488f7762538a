"""The output messages of a run, as dataclasses: what each output channel
of the log carries (``docs/log-format.md``).

Inputs are the events of :mod:`teapluck.vocab.events` and commands the
dataclasses of :mod:`teapluck.vocab.commands`; the outputs the machine and
the core build as plain dicts are described here, so that every logged
message has one dataclass the JSON schemas are generated from
(:mod:`teapluck.vocab.schemas`). A field with a default may be absent from
a message (an attempt that never found a target has no ``frame_index``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from teapluck.vocab.targets import Target


@dataclass(frozen=True, slots=True)
class Transition:
    """A state change of the machine (or an internal transition)."""

    seq: int
    t_ns: int
    trigger: str
    source: str
    dest: str
    internal: bool
    why: str


@dataclass(frozen=True, slots=True)
class DetectorFired:
    """A detector raised a machine trigger."""

    seq: int
    t_ns: int
    detector: str
    trigger: str
    value: float


@dataclass(frozen=True, slots=True)
class PositionerMove:
    """Where the positioner was sent (positioner mm)."""

    seq: int
    t_ns: int
    x_mm: float
    y_mm: float


@dataclass(frozen=True, slots=True)
class Attempt:
    """One pluck attempt's outcome (Table 5). The machine builds one when
    it chooses a target and replaces fields as the attempt runs; ``seq``,
    ``t_ns``, ``outcome`` and ``detail`` are set when it closes."""

    seq: int
    t_ns: int
    attempt: int
    outcome: str
    target: Target | None
    detail: str
    frame_index: int = 0
    clamped_at_n: float = field(default=0.0, metadata={"log": "clamp_force_n"})
    """The force measured when the clamp stopped (logged as ``clamp_force_n``;
    the threshold it stopped at is ``control.clamp_force_n``)."""
    peak_force_n: float = 0.0
    pull_mm: float = 0.0
    retry: int = 0

    def log_fields(self) -> dict[str, Any]:
        """The logged message without ``seq``/``t_ns`` (the core stamps
        those), in the log's key order; an attempt without a target carries
        no force or travel fields."""
        if self.target is None:
            return {"attempt": self.attempt, "target": None, "detail": self.detail, "outcome": self.outcome}
        return {"attempt": self.attempt, "target": self.target.to_dict(), "frame_index": self.frame_index,
                "clamp_force_n": self.clamped_at_n, "peak_force_n": self.peak_force_n,
                "pull_mm": self.pull_mm, "retry": self.retry, "detail": self.detail, "outcome": self.outcome}


@dataclass(frozen=True, slots=True)
class CoreError:
    """Host I/O that failed (a command that could not be sent, ...)."""

    seq: int
    t_ns: int
    where: str
    error: str


@dataclass(frozen=True, slots=True)
class RunSummary:
    """The end-of-run summary, written once (by a run, a study trial or the
    rig's self-test: the plucking fields are absent from the last)."""

    exit_reason: str
    t_ns: int
    attempts: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    success_rate: float = 0.0
    true_outcomes: tuple[str, ...] = ()
    true_counts: dict[str, int] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)
    dropped_frames: int = 0
    vision: dict[str, Any] = field(default_factory=dict)
    selftest: dict[str, Any] = field(default_factory=dict)


OUTPUT_MESSAGES: dict[str, type] = {
    "transition": Transition,
    "detector": DetectorFired,
    "positioner": PositionerMove,
    "attempt": Attempt,
    "error": CoreError,
}
"""Output kind (a key of ``OUTPUT_TOPICS``) -> its message; commands are
the finger's command dataclasses."""
