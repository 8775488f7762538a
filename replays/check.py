"""Replay check: re-execute a log's inputs and compare every output.

The logged input events -- whatever kinds the runtime has
(:func:`teapluck.vocab.events.event_from_dict` decodes them; nothing here
lists them) -- are fed, in logged order, through a new core and the same
machine built from the logged configuration, against a :class:`ReplayFinger`
and :class:`ReplayPositioner` that only accept commands
(:mod:`.replay_source`). Every output the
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
and outputs around it and what the replay made instead (:mod:`.compare`).
"""
from __future__ import annotations

import dataclasses
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from teapluck.replays.compare import Comparer, Divergence
from teapluck.replays.logs import LogMessage, LogReader, open_log
from teapluck.replays.replay_source import LogSource, ReplayFinger, ReplayPositioner
from teapluck.runtime.config import Config, as_logged_before
from teapluck.runtime.core import Core
from teapluck.runtime.machine import Plucker
from teapluck.runtime.recorder import McapRecorder
from teapluck.vocab.clock import ms
from teapluck.vocab.errors import ConfigError, LogError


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
    if isinstance(raw, dict):  # keys newer than the log: the values it ran with
        raw = as_logged_before(raw)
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
    cmp = Comparer()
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
