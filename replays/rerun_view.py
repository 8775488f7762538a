"""A run log as a Rerun recording.

Entity layout (the contract the tests read back):

* ``camera/image`` -- frames as ``EncodedImage``: the logged JPEG/PNG bytes
  passed through, never decoded (batched with ``send_columns``).
* ``camera/image/targets`` -- detected target boxes; ``camera/image/picks``
  -- picking points (from ``/vision/detections``).
* ``camera/image/mask`` -- the segmentation mask (``SegmentationImage``,
  class 1 = tender leaf, a light magenta fill; class 2 its outline, solid
  magenta, so it shows on green foliage) of the logged configuration's
  vision stage. Decoding and segmenting every 720p frame would cost more
  than the rest of the conversion together, so by default
  (``masks="attempts"``) it is computed lazily, only for the frames the
  machine chose a target from (the frames that matter when looking at an
  attempt), and shown until that attempt ends; ``masks="all"`` does every
  frame (slow), ``"none"`` none.
* ``camera/image/target``, ``camera/image/others``, ``attempts/table``, ``attempts/table5`` and the
  ``attempt`` timeline: :mod:`teapluck.replays.rerun_attempts`.
* Recording properties (``run``, ``config``) and the start time:
  :mod:`teapluck.replays.rerun_layout`, which also holds the blueprint.
* ``force/newtons`` -- the clamping force, in bulk with ``send_columns``;
  ``force/clamp_force_n`` and ``force/release_force_n`` -- the thresholds as
  flat lines; ``force/attempts`` -- one marker per attempt (at its peak
  force, coloured by outcome).
* ``motors/<name>`` -- motor positions (steps), in bulk.
* ``machine/state`` -- the state lane (``StateChange``; ``StateConfiguration``
  gives every state a label and a colour).
* ``events`` -- transitions, commands, detector firings, timeouts, operator
  and link events, errors as ``TextLog``; ``attempts`` -- one ``TextLog`` per
  attempt with its outcome.

Timelines: ``run_time`` (the MCAP log time: the core's clock since the start
of the run) everywhere, and ``device_time`` (the device's own clock) on
device data. Rerun reserves the name ``log_time`` for its own wall clock.
"""
from __future__ import annotations

import gc
import json
import re
import sys
import threading
import zlib
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from teapluck.vocab.events import MOTORS
from teapluck.runtime.foxglove import VIEWER_TOPICS
from teapluck.vocab.topics import DEFAULT_INPUT_TOPIC, IMAGE_TOPIC, INPUT_TOPICS, OUTPUT_TOPICS
from teapluck.replays.logfile import Progress, check_fields, decode_image, loads, open_log, refuse_json_constant
from teapluck.replays.rerun_attempts import Attempts, log_styles
from teapluck.replays.rerun_layout import blueprint, send_properties

__all__ = ["ConvertStats", "FooterIndex", "blueprint", "log_to_rerun", "machine_states", "state_colour"]

BATCH = 20_000  # samples per send_columns call: bounded memory for any log length
IMAGE_BATCH = 32  # frames per send_columns call (~4 MB of 720p JPEG): interleaved A/B, 10-min log: 6.5 s vs 7.0-7.5 s for 16
FLUSH_BYTES = 32 << 20  # frame bytes handed to Rerun per wait for its sink; two such windows in flight (_Images.flush)
FOOTER_BYTES_PER_BATCH = 14 << 10  # window shrink per frame batch indexed in Rerun's footer (see FooterIndex)
MIN_FLUSH_BYTES = 4 << 20  # the smallest window between waits that the footer's growth may shrink it to (FooterIndex)
TRIM_BYTES = 256 << 20  # frame bytes between heap trims (every 64 MB: +30 % system time, 60-min peak no lower)
FRAME_RING = 64  # encoded frames kept for lazy masks (detections lag their frames)
MASK_QUEUE = 16  # frames waiting for the mask worker (each holds a ~1 MB log chunk): bursts never block the converter
STATE_COLOURS = {
    "idle": 0x9E9E9EFF, "cycle_detect": 0x42A5F5FF, "cycle_approach": 0x26C6DAFF,
    "cycle_clamp": 0xFFA726FF, "cycle_pull": 0xAB47BCFF, "cycle_open": 0x66BB6AFF,
    "cycle_reset": 0x8D6E63FF, "fault": 0xEF5350FF, "stopped": 0x616161FF,
}
OUTCOME_COLOURS = {"success": 0x43A047FF, "clamp_broken": 0xE53935FF, "slipping": 0xFB8C00FF,
                   "incomplete": 0xFDD835FF, "no_target": 0x9E9E9EFF, "fault": 0xB71C1CFF}
MASK_MODES = ("attempts", "all", "none")
MASK_FILL = (255, 0, 255, 70)  # magenta: contrasts with green foliage and with the cyan target
MASK_OUTLINE = (255, 0, 255, 255)
DETECTIONS_TOPIC = INPUT_TOPICS["detections"]


def state_colour(state: str) -> int:
    """A fixed colour per state; states this table does not know (new fault
    states, say) get their family's colour (``fault_*`` red) or a stable
    colour from their name."""
    if state in STATE_COLOURS:
        return STATE_COLOURS[state]
    if state.startswith("fault"):
        shade = zlib.crc32(state.encode()) % 64
        return ((0xC0 + shade // 2) << 24) | ((0x30 + shade) << 16) | (0x30 << 8) | 0xFF
    h = zlib.crc32(state.encode())
    return ((0x40 + h % 0xA0) << 24) | ((0x40 + (h >> 8) % 0xA0) << 16) | ((0x40 + (h >> 16) % 0xA0) << 8) | 0xFF


def machine_states() -> list[str]:
    """Every state of the current machine, as transition records name them
    (``parent_child``), read from its structure -- not a copied list."""
    try:
        from teapluck.runtime.machine import STATES
    except ImportError:  # pragma: no cover
        return list(STATE_COLOURS)
    out: list[str] = []

    def walk(items: Iterable[Any], prefix: str) -> None:
        for s in items:
            if isinstance(s, str):
                out.append(prefix + s)
            elif isinstance(s, dict):
                name = prefix + str(s.get("name"))
                out.append(name)
                walk(s.get("children", []), name + "_")
    walk(STATES, "")
    return out


def state_configuration(states: Iterable[str]) -> Any:
    import rerun as rr

    vals = list(dict.fromkeys(states))
    return rr.StateConfiguration(values=vals, labels=[s.replace("cycle_", "") for s in vals],
                                 colors=[state_colour(s) for s in vals])


@dataclass
class FooterIndex:
    """What a recording saved with Rerun's footer has indexed so far, shared
    by the logs saved into it (:func:`log_to_rerun`'s ``footer``).

    Why: the file sink keeps the footer's chunk index in memory until the
    file is closed, and it grows with the number of chunks -- measured over
    a 60-minute log (3,400 frame batches, ~5,000 chunks in all), Rerun's
    heap grew from ~31 to ~80 MB with the footer, most of it in the first
    half, and stayed at ~50 MB without it. So that the converter's peak
    memory does not grow with the log's length, the window of frame bytes
    handed to Rerun between waits for its sink shrinks by
    :data:`FOOTER_BYTES_PER_BATCH` per batch already indexed
    (:meth:`flush_window`), front-loaded like the growth: from
    :data:`FLUSH_BYTES` (32 MB) down to :data:`MIN_FLUSH_BYTES` (4 MB),
    which a log at 30 fps reaches after ~36 minutes (2,050 batches of 32
    frames). Two windows are in flight at a time (:meth:`_Images.flush`),
    so Rerun holds at most 64 MB, then 8 MB, of frames, as it did with one
    window of twice the size. With a floor of twice the size (reached after
    ~30 minutes) a 60-minute log still crept: interleaved, three pairs,
    median RSS 327-329 MB in its last tenth and peaks of 338-343 MB,
    against 301-310 MB and 314-320 MB (36.6-40.4 s against 35.5-39.8 s).
    ``--no-footer`` has no index. Shorter windows mean more waits: how much
    slower a long log converts is in ``docs/guide.md``."""

    batches: int = 0

    def flush_window(self) -> int:
        floor = min(MIN_FLUSH_BYTES, FLUSH_BYTES)
        return max(floor, FLUSH_BYTES - FOOTER_BYTES_PER_BATCH * self.batches)


@dataclass
class ConvertStats:
    messages: int = 0
    force_samples: int = 0
    motor_samples: int = 0
    frames: int = 0
    frames_recorded: int = 0  # fewer than ``frames`` with ``max_fps``
    masks: int = 0
    transitions: int = 0
    attempts: int = 0
    states: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


class _Columns:
    """Buffers one scalar series and flushes it with ``send_columns``."""

    def __init__(self, rec: Any, entity: str, device: bool) -> None:
        self.rec, self.entity, self.device = rec, entity, device
        self.t: list[int] = []
        self.dev: list[int] = []
        self.v: list[float] = []

    def add(self, t_ns: int, device_us: int, v: float) -> None:
        self.t.append(t_ns)
        self.dev.append(device_us)
        self.v.append(v)
        if len(self.t) >= BATCH:
            self.flush()

    def flush(self) -> None:
        if self.t:
            self.send(np.asarray(self.t, np.int64), np.asarray(self.dev, np.int64), np.asarray(self.v, np.float64))
        self.t, self.dev, self.v = [], [], []

    def send(self, t: np.ndarray, dev: np.ndarray, v: np.ndarray) -> None:
        import rerun as rr

        idx = [_time_col(t)]
        if self.device:
            idx.append(rr.TimeColumn("device_time", duration=(dev * 1000).astype("timedelta64[ns]")))
        rr.send_columns(self.entity, indexes=idx, columns=rr.Scalars.columns(scalars=v), recording=self.rec)


class _Images:
    """Encoded frames, batched into ``send_columns`` calls; the blobs go to
    Rerun as one Arrow list array (one copy of the bytes, no per-frame
    conversion)."""

    def __init__(self, rec: Any, max_fps: float | None = None, footer: FooterIndex | None = None) -> None:
        self.rec = rec
        self.footer = footer
        self.t: list[int] = []
        self.blobs: list[Any] = []
        self.types: list[str] = []
        self.min_gap = int(1e9 / max_fps) if max_fps else 0
        self.last_t: int | None = None
        self.sent = 0
        self.unflushed = 0
        self.untrimmed = 0
        self._flusher: threading.Thread | None = None  # the wait for Rerun's sink, running (flush)

    def add(self, t_ns: int, data: Any, fmt: str) -> None:
        if self.min_gap:
            if self.last_t is not None and 0 <= t_ns - self.last_t < self.min_gap:
                return
            self.last_t = t_ns
        self.t.append(t_ns)
        self.blobs.append(data)
        self.types.append(_media(fmt))
        if len(self.t) >= IMAGE_BATCH:
            self.flush()

    def flush(self) -> None:
        import pyarrow as pa
        import rerun as rr

        if not self.t:
            return
        offsets = np.zeros(len(self.blobs) + 1, np.int64)
        np.cumsum([len(b) for b in self.blobs], out=offsets[1:])
        if offsets[-1] < 1 << 31:
            # one copy into one buffer by Arrow, which lets go of the GIL while it copies (a
            # bytes.join holds it: ~0.8 s of a 10-minute log the reader thread could not run)
            values = pa.concat_arrays([pa.Array.from_buffers(pa.uint8(), len(b), [None, pa.py_buffer(b)])
                                       for b in self.blobs], memory_pool=_arrow_pool())
            blobs = pa.Array.from_buffers(rr.components.BlobBatch._ARROW_DATATYPE, len(self.blobs),
                                          [None, pa.py_buffer(offsets.astype(np.int32))], children=[values])
        else:  # pragma: no cover - 2 GB of frames in one batch
            blobs = [bytes(b) for b in self.blobs]
        # media types as one Arrow array: Rerun's per-string conversion of a list costs more than the blobs
        types = pa.array(self.types, pa.utf8())
        rr.send_columns("camera/image", indexes=[_time_col(self.t)],
                        columns=rr.EncodedImage.columns(blob=blobs, media_type=types), recording=self.rec)
        self.sent += len(self.t)
        self.unflushed += int(offsets[-1])
        self.untrimmed += int(offsets[-1])
        if self.footer is not None:
            self.footer.batches += 1
        if self.unflushed >= (FLUSH_BYTES if self.footer is None else self.footer.flush_window()):
            # Rerun's sink queue is unbounded: wait for it to write what it had at the last
            # wait, or a slow disk would let a fast converter pile the frames up in memory. The
            # wait for this window runs on its own thread meanwhile: waiting for each window on
            # this one left Rerun's writer idle while the next was made (10-minute log, 3x3
            # interleaved: 5.4-6.2 s against 5.9-6.5 s with one 64 MB window, same peak)
            self.wait()
            self._flusher = threading.Thread(target=self.rec.flush, name="teapluck-rerun-flush", daemon=True)
            self._flusher.start()
            self.unflushed = 0
            if self.untrimmed >= TRIM_BYTES:  # in bytes, not waits: the window shrinks (FooterIndex)
                release_freed_memory()
                self.untrimmed = 0
        self.t, self.blobs, self.types = [], [], []

    def wait(self) -> None:
        """Until Rerun's sink has written what it had at the last window's end."""
        if self._flusher is not None:
            self._flusher.join()
            self._flusher = None


class _Bulk:
    """Raw force or motor messages, decoded a batch at a time by Arrow's JSON
    reader (newline-delimited JSON, an explicit schema): in C++, without the
    GIL, about twice as fast as a regex pass with ``int``/``float`` over the
    captures (a 10-minute log has 600 000 force samples), and with ``json``'s
    values (correctly rounded doubles, 64-bit integers). A chunk's bodies are
    joined as they come (the reader hands out views into its chunk, which
    must not be kept alive for the 20 000 samples of a batch). A batch Arrow
    does not read exactly -- a field missing or of another type, not three
    motors, not JSON -- is decoded with ``json`` message by message instead,
    with the reader's field check (:func:`check_fields`): what is readable
    gives the same samples, the rest is skipped and reported."""

    def __init__(self, rec: Any, kind: str, skip: Callable[[str, int, str], None]) -> None:
        self.rec, self.kind = rec, kind
        self.skip = skip  # skip(topic, log_time, why): a message that could not be used, counted by the reader
        self.parts: list[bytes] = []
        self.n = 0
        self.cols = ([_Columns(rec, "force/newtons", True)] if kind == "force"
                     else [_Columns(rec, f"motors/{m}", True) for m in MOTORS])
        self.count = 0
        self.first_t: int | None = None
        self.last_t = 0

    def extend(self, bodies: list[Any]) -> None:
        self.parts.append(b"\n".join(bodies))
        self.n += len(bodies)
        if self.n >= BATCH:
            self.flush()

    def flush(self) -> None:
        if not self.n:
            return
        text = b"\n".join(self.parts)
        n = self.n
        got = _arrow_rows(text, self.kind, n)
        t, dev, vals = got if got is not None else self._json_columns(text, n)
        self.parts, self.n = [], 0
        if not len(t):
            return
        for c, v in zip(self.cols, vals):
            c.send(t, dev, v)
        self.count += len(t)
        if self.first_t is None:
            self.first_t = int(t[0])
        self.last_t = int(t[-1])

    def _json_columns(self, text: bytes, n: int) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """The batch decoded with ``json``, message by message: one that is
        not JSON or lacks a field is skipped and counted in :attr:`problems`."""
        try:
            rows: list[Any] = _json_rows(text)
        except (ValueError, UnicodeDecodeError, RecursionError):
            rows = []
        if len(rows) != n:  # something is not JSON: decode line by line (the recorder writes one per line)
            rows = []
            for line in text.split(b"\n"):
                try:
                    rows.append(loads(line))
                except ValueError as e:
                    rows.append(e)
        force = self.kind == "force"
        topic = INPUT_TOPICS[self.kind]
        t, dev, vals = [], [], []
        for r in rows:
            try:
                if isinstance(r, Exception):
                    raise r
                check_fields(topic, r)
                row = (int(r["t_ns"]), int(r["device_us"]),
                       (float(r["newtons"]),) if force else tuple(float(r["motors"][i]["position"]) for i in range(3)))
            except (ValueError, UnicodeDecodeError) as e:
                at = r.get("t_ns") if isinstance(r, dict) else None
                self.skip(topic, at if type(at) is int else None, str(e))
                continue
            t.append(row[0])
            dev.append(row[1])
            vals.append(row[2])
        cols = np.asarray(vals, np.float64).reshape(-1, 1 if force else 3)
        return np.asarray(t, np.int64), np.asarray(dev, np.int64), [cols[:, i] for i in range(cols.shape[1])]


def _arrow_pool() -> Any:
    """Arrow memory for the conversion, from the system allocator (pyarrow's
    default pool, mimalloc, holds on to what it frees: 10-15 MB more peak
    RSS on a 10-minute log, no faster)."""
    import pyarrow as pa

    return pa.system_memory_pool()


def _arrow_rows(text: bytes, kind: str, n: int) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]] | None:
    """``(t_ns, device_us, [value columns])`` of ``n`` force or motor bodies
    (one per line) read by Arrow, or ``None`` if Arrow cannot read exactly
    that (the caller then uses ``json``)."""
    import pyarrow as pa
    import pyarrow.json as pj

    # every field of the message (docs/log-format.md), so that a value of another type or out of
    # the 64-bit range sends the batch to the validating json path
    value = ([("raw", pa.int64()), ("newtons", pa.float64())] if kind == "force" else
             [("motors", pa.list_(pa.struct([("position", pa.int64()), ("moving", pa.bool_()),
                                             ("stalled", pa.bool_()), ("limit", pa.bool_())])))])
    schema = pa.schema([("kind", pa.string()), ("seq", pa.int64()), ("t_ns", pa.int64()),
                        ("device_us", pa.int64()), *value])
    try:
        table = pj.read_json(pa.BufferReader(text),
                             read_options=pj.ReadOptions(use_threads=False, block_size=len(text) + 1),
                             parse_options=pj.ParseOptions(explicit_schema=schema,
                                                           unexpected_field_behavior="ignore"),
                             memory_pool=_arrow_pool())
    except (pa.ArrowException, ValueError):
        return None
    if table.num_rows != n or any(c.null_count for c in table.columns):
        return None
    t = table.column("t_ns").to_numpy()
    dev = table.column("device_us").to_numpy()
    if not _all_equal(table.column("kind"), kind):
        return None
    if kind == "force":
        v = table.column("newtons").to_numpy()
        return (t, dev, [v]) if np.isfinite(v).all() else None
    motors = table.column("motors").combine_chunks()
    each = motors.flatten()
    pos = each.field("position")
    if (motors.value_lengths().to_numpy() != 3).any() or each.null_count or pos.null_count:
        return None
    p = pos.to_numpy().reshape(-1, 3).astype(np.float64)
    return t, dev, [p[:, i] for i in range(3)]


def _all_equal(col: Any, value: str) -> bool:
    import pyarrow.compute as pc

    return bool(pc.all(pc.equal(col, value)).as_py())


_SPACE = re.compile(r"\s*")


def _json_rows(text: bytes) -> list[Any]:
    """The JSON values in ``text``, one after the other (each may span lines)."""
    s = text.decode("utf-8")
    dec = json.JSONDecoder(parse_constant=refuse_json_constant)  # NaN, Infinity: not JSON
    rows, i = [], _SPACE.match(s, 0).end()
    while i < len(s):
        obj, i = dec.raw_decode(s, i)
        rows.append(obj)
        i = _SPACE.match(s, i).end()
    return rows


class _TextRows:
    """``TextLog`` rows of one entity, batched into ``send_columns`` calls."""

    def __init__(self, rec: Any, entity: str) -> None:
        self.rec, self.entity = rec, entity
        self.t: list[int] = []
        self.text: list[str] = []
        self.level: list[str] = []

    def add(self, t_ns: int, text: str, level: str) -> None:
        self.t.append(int(t_ns))
        self.text.append(text)
        self.level.append(level)
        if len(self.t) >= 4096:
            self.flush()

    def flush(self) -> None:
        import rerun as rr

        if not self.t:
            return
        rr.send_columns(self.entity, indexes=[_time_col(self.t)],
                        columns=rr.TextLog.columns(text=self.text, level=self.level), recording=self.rec)
        self.t, self.text, self.level = [], [], []


_DET_KEYS = (b'"frame_t_ns":', b'"seq":', b'"box":', b'"picking_point":')
_DET_T_RE = re.compile(rb'"frame_t_ns":(-?\d+)[,}]')
_DET_SEQ_RE = re.compile(rb'"seq":(-?\d+)[,}]')
_BOX_RE = re.compile(rb'"box":\[([^\]]*)\]')
_PICK_RE = re.compile(rb'"picking_point":\[([^\]]*)\]')


class _Detections:
    """Target boxes and picking points per frame, batched (one row per
    detections input, empty rows clear the previous frame's).

    A chunk's detections are read with a few regex passes over their joined
    bodies (a ``json.loads`` of each -- 8 targets, ~1 kB -- was the largest
    Python cost left after the bulk series), checked body by body: each has
    one ``frame_t_ns`` and ``seq``, and as many picking points as boxes,
    each box four numbers and each point two. Chunks that do not fit are
    decoded with ``json``: same result."""

    def __init__(self, rec: Any) -> None:
        self.rec = rec
        self.t: list[int] = []
        self.lengths: list[int] = []
        self.boxes: list[np.ndarray] = []  # (n, 4) per chunk
        self.picks: list[np.ndarray] = []  # (n, 2) per chunk

    def extend(self, bodies: list[Any], skip: Callable[[str, int | None, str], None]) -> list[tuple[Any, ...]]:
        """Add a chunk's detections; ``(seq, frame_t_ns, boxes, picking
        points)`` of those with targets are returned (for the lazy masks and
        the chosen target)."""
        text = b"\n".join(bodies)
        got = self._fast(text, bodies)
        if got is None:
            got = self._slow(bodies, skip)
        ts, seqs, lengths, boxes, picks = got
        self.t += ts
        self.lengths += lengths
        self.boxes.append(boxes)
        self.picks.append(picks)
        if len(self.t) >= 1024:
            self.flush()
        out, at = [], 0
        for q, t, n in zip(seqs, ts, lengths):
            if n and q is not None:
                out.append((q, t, boxes[at:at + n], picks[at:at + n]))
            at += n
        return out

    @staticmethod
    def _fast(text: bytes, bodies: list[Any]) -> tuple[list[int], list[Any], list[int], np.ndarray, np.ndarray] | None:
        ends = np.cumsum(np.fromiter(map(len, bodies), np.int64, len(bodies)) + 1).tolist()
        starts = [0] + ends[:-1]
        counts = [[text.count(k, a, e) for k in _DET_KEYS] for a, e in zip(starts, ends)]
        if any(c[0] != 1 or c[1] != 1 or c[2] != c[3] for c in counts):
            return None
        ts, seqs = _DET_T_RE.findall(text), _DET_SEQ_RE.findall(text)
        boxes, picks = _BOX_RE.findall(text), _PICK_RE.findall(text)
        lengths = [c[2] for c in counts]
        if (len(ts) != len(bodies) or len(seqs) != len(bodies) or len(boxes) != sum(lengths) or len(picks) != len(boxes)
                or any(b.count(b",") != 3 for b in boxes) or any(p.count(b",") != 1 for p in picks)):
            return None
        try:
            fb = _floats(boxes).reshape(-1, 4)
            fp = _floats(picks).reshape(-1, 2)
        except ValueError:
            return None
        return list(map(int, ts)), list(map(int, seqs)), lengths, fb, fp

    @staticmethod
    def _slow(bodies: list[Any], skip: Callable[[str, int, str], None]
              ) -> tuple[list[int], list[Any], list[int], np.ndarray, np.ndarray]:
        ts, seqs, lengths, boxes, picks = [], [], [], [], []
        for body in bodies:
            try:
                d = loads(body)
                check_fields(DETECTIONS_TOPIC, d)
                t = int(d["frame_t_ns"])
                targets = d.get("targets") or []
                bs = [[float(v) for v in x["box"]] for x in targets]
                ps = [[float(v) for v in x["picking_point"]] for x in targets]
            except ValueError as e:
                skip(DETECTIONS_TOPIC, None, str(e))
                continue
            ts.append(t)
            seqs.append(d.get("seq"))
            lengths.append(len(bs))
            boxes += bs
            picks += ps
        return (ts, seqs, lengths, np.asarray(boxes, np.float32).reshape(-1, 4),
                np.asarray(picks, np.float32).reshape(-1, 2))

    def flush(self) -> None:
        import rerun as rr

        if not self.t:
            return
        flat = np.concatenate(self.boxes)
        picks = np.concatenate(self.picks)
        idx = [_time_col(self.t)]
        rr.send_columns("camera/image/targets", indexes=idx, recording=self.rec,
                        columns=rr.Boxes2D.columns(half_sizes=flat[:, 2:] / 2, centers=flat[:, :2] + flat[:, 2:] / 2)
                        .partition(self.lengths))
        rr.send_columns("camera/image/picks", indexes=idx, recording=self.rec,
                        columns=rr.Points2D.columns(positions=picks).partition(self.lengths))
        self.t, self.lengths, self.boxes, self.picks = [], [], [], []


def _floats(parts: list[bytes]) -> np.ndarray:
    """The comma-separated numbers of ``parts`` as float32, each parsed as
    ``json`` does (to float64, then rounded): ``float`` over the split text
    is about twice as fast as numpy's bytes-to-float cast."""
    if not parts:
        return np.empty(0, np.float32)
    items = b",".join(parts).split(b",")
    return np.fromiter(map(float, items), np.float64, len(items)).astype(np.float32)


def _time_col(t: list[int] | np.ndarray) -> Any:
    import rerun as rr

    return rr.TimeColumn("run_time", duration=np.asarray(t, np.int64).astype("timedelta64[ns]"))


class _Masks:
    """Lazy segmentation masks with the logged configuration's vision stage,
    computed on a worker thread (JPEG decoding and the segmentation release
    the GIL) so they overlap the rest of the conversion; a short queue keeps
    memory bounded. :meth:`close` waits for the last and re-raises a failure."""

    def __init__(self, rec: Any, cfg: dict[str, Any], mode: str) -> None:
        if mode not in MASK_MODES:
            raise ValueError(f"masks: must be one of {', '.join(MASK_MODES)}, got {mode!r}")
        self.rec, self.mode = rec, mode
        self.problems: list[str] = []
        self.frames: OrderedDict[int, tuple[str, bytes]] = OrderedDict()
        self.dets: OrderedDict[int, int] = OrderedDict()  # seq -> frame_t_ns of recent detections with targets
        self.done: set[int] = set()
        self.count = 0
        self._stage: Any = None
        self._vision = _section(cfg, "vision")
        self._queue: Any = None
        self._thread: Any = None
        self._error: BaseException | None = None

    def frame(self, t_ns: int, fmt: str, data: bytes) -> None:
        if self.mode == "all":
            self._submit(t_ns, fmt, data)
        elif self.mode == "attempts":
            self.frames[t_ns] = (fmt, data)
            while len(self.frames) > FRAME_RING:
                self.frames.popitem(last=False)

    def detected(self, seq: int, frame_t_ns: int) -> None:
        """Detections input ``seq`` found targets in the frame at ``frame_t_ns``."""
        if self.mode == "attempts":
            self.dets[seq] = frame_t_ns
            while len(self.dets) > FRAME_RING:
                self.dets.popitem(last=False)

    def transition(self, d: dict[str, Any]) -> None:
        """A transition caused by a detections input (same ``seq``) chose a
        target from that input's frame: mask it. (Looked up by ``seq``, not
        "the last detections": a batch's detections are handled before its
        transitions.)"""
        if self.mode != "attempts" or d.get("internal"):
            return
        seq = d.get("seq")
        t = None if seq is None else self.dets.get(seq)
        if t is not None and t not in self.done and t in self.frames:
            self.done.add(t)
            self._submit(t, *self.frames[t])

    def _submit(self, t_ns: int, fmt: str, data: bytes) -> None:
        import queue
        import threading

        if self._error is not None:
            raise self._error
        if self._thread is None:
            self._queue = queue.Queue(MASK_QUEUE)
            self._thread = threading.Thread(target=self._work, name="teapluck-masks", daemon=True)
            self._thread.start()
        self._queue.put((t_ns, fmt, data))

    def _work(self) -> None:
        from contextlib import nullcontext

        from teapluck.vision.segment import without_compiled_kernels

        # a few masks (one per attempt) do not repay numba's start-up: ~0.9 s of CPU
        # a conversion would otherwise spend; every frame's mask (``all``) does
        with nullcontext() if self.mode == "all" else without_compiled_kernels():
            while True:
                item = self._queue.get()
                if item is None:
                    return
                if self._error is None:
                    try:
                        self._mask(*item)
                    except BaseException as e:  # re-raised on the converting thread
                        self._error = e

    def close(self) -> None:
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        if self._error is not None:
            raise self._error

    def _make_stage(self) -> Any:
        """The logged configuration's vision stage; ``False`` (masks off, a
        problem saying why) when the log's vision settings are unusable."""
        from teapluck.runtime.config import Config, VisionConfig
        from teapluck.vocab.errors import ConfigError
        from teapluck.vision.stage import VisionStage

        known = VisionConfig().__dict__
        try:
            cfg = Config()
            cfg.update({"vision": {k: v for k, v in self._vision.items() if k in known}})
            return VisionStage.from_config(cfg.check().vision)
        except (ConfigError, ValueError, TypeError, OSError) as e:
            self.problems.append(f"no masks: the log's vision configuration is unusable ({e})")
            return False

    def _mask(self, t_ns: int, fmt: str, data: bytes) -> None:
        import cv2
        import rerun as rr

        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            return
        if self._stage is None:
            self._stage = self._make_stage()
        if self._stage is False:
            return
        mask = (self._stage.segment(img) > 0).astype(np.uint8)
        # class 1 inside, 2 on the outline (a 1-pixel morphological gradient): visible on green leaves
        mask[cv2.morphologyEx(mask, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0] = 2
        # set_time is per thread: this worker's clock, not the converter's
        rr.set_time("run_time", duration=np.timedelta64(t_ns, "ns"), recording=self.rec)
        rr.log("camera/image/mask", rr.SegmentationImage(mask, opacity=1.0), recording=self.rec)
        self.count += 1


def _section(cfg: dict[str, Any], name: str) -> dict[str, Any]:
    """A configuration section of the log's metadata; ``{}`` where it is not a table."""
    v = cfg.get(name)
    return v if isinstance(v, dict) else {}


def _t(rec: Any, t_ns: int) -> None:
    import rerun as rr

    rr.set_time("run_time", duration=np.timedelta64(int(t_ns), "ns"), recording=rec)


def _fields(d: dict[str, Any], skip: tuple[str, ...] = ("seq", "t_ns", "kind")) -> str:
    return ", ".join(f"{k}={v}" for k, v in d.items() if k not in skip)


def log_to_rerun(path: str | Path, rec: Any, progress: Progress | None = None,
                 masks: str = "attempts", max_fps: float | None = None,
                 footer: FooterIndex | None = None, properties: bool = True) -> ConvertStats:
    """Stream one log into the recording stream ``rec`` (constant memory:
    bulk series are flushed every :data:`BATCH` samples). ``max_fps``: put
    at most that many frames per second of log time in the recording
    (``stats.frames`` still counts the log's; masks still use every frame).
    ``footer``: when ``rec`` saves to a file with Rerun's footer, that
    file's :class:`FooterIndex` (one per recording, shared by the logs
    saved into it), so the sink's window allows for the index's growth.
    ``properties``: send the log's metadata as the recording's properties
    and start time (:func:`~teapluck.replays.rerun_layout.send_properties`;
    with several logs in one recording, the caller sends the first's)."""
    if max_fps is not None and not max_fps > 0:
        raise ValueError(f"max_fps: must be > 0, got {max_fps!r}")
    with _interpreter_tuned(), _arrow_pool_for_conversion():
        return _log_to_rerun(path, rec, progress, masks, max_fps, footer, properties)


SWITCH_INTERVAL_S = 0.001  # GIL hand-over while converting (Python's default: 5 ms)
GC_THRESHOLD0 = 50_000  # young-generation collection threshold while converting (Python's default: 700)


@contextmanager
def _interpreter_tuned() -> Iterator[None]:
    """Two interpreter settings for the length of a conversion, restored after.

    * The switch interval: the log reader's thread drops the GIL for every
      file read, zstd block and CRC, and with the default 5 ms it then waits
      up to 5 ms to get it back from the converting thread -- the two ran
      mostly in turn instead of together. 1 ms measured ~10 % faster.
    * The cyclic GC's first threshold: a 10-minute log allocates millions
      of short-lived tracked objects (regex match tuples, memoryviews), and
      collections every 700 allocations cost ~0.5-1 s of CPU; nothing here
      builds reference cycles that need collecting promptly."""
    switch, thresholds = sys.getswitchinterval(), gc.get_threshold()
    sys.setswitchinterval(min(switch, SWITCH_INTERVAL_S))
    gc.set_threshold(max(thresholds[0], GC_THRESHOLD0), *thresholds[1:])
    try:
        yield
    finally:
        sys.setswitchinterval(switch)
        gc.set_threshold(*thresholds)


@contextmanager
def _arrow_pool_for_conversion() -> Iterator[None]:
    """pyarrow's default memory pool set to the system allocator for the
    length of a conversion, restored after. The arrays Rerun's SDK builds
    from ours (time columns, media types, boxes) come from the default pool,
    and pyarrow's default, mimalloc, keeps what it frees: its committed
    memory grew from 11 MB over a 10-minute log to 20 MB over a 60-minute
    one. The system allocator's freed memory goes back with
    :func:`release_freed_memory`."""
    import pyarrow as pa

    before = pa.default_memory_pool()
    pa.set_memory_pool(_arrow_pool())
    try:
        yield
    finally:
        pa.set_memory_pool(before)


def release_freed_memory() -> None:
    """Give the C heap's freed pages back to the system (glibc's
    ``malloc_trim``; nothing elsewhere).

    glibc keeps memory that is freed in the middle of its heaps: a
    conversion frees megabytes a second on three threads (decompressed log
    chunks, joined bodies, Arrow buffers Rerun has written), and without
    this the process's resident memory crept up by ~45 MB over a 60-minute
    log (269 MB median in its first tenth, 316 MB in its last) while the
    memory in use stayed flat. Called at the first wait for the sink after
    every :data:`TRIM_BYTES` of frames, the resident memory stays flat. It
    drops the GIL while it runs (a ctypes call)."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


@lru_cache(maxsize=1)
def _malloc_trim() -> Any:
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        fn = getattr(ctypes.CDLL(None), "malloc_trim", None)  # glibc; musl has none
    except OSError:  # pragma: no cover
        return None
    if fn is not None:
        fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return fn


def _log_to_rerun(path: str | Path, rec: Any, progress: Progress | None, masks: str,
                  max_fps: float | None, footer: FooterIndex | None, properties: bool = True) -> ConvertStats:
    import rerun as rr

    stats = ConvertStats()
    reader = open_log(path)
    meta = reader.metadata
    offset = reader.time_offset_ns
    cfg = meta.get("config", {}) if isinstance(meta.get("config"), dict) else {}
    ctl = _section(cfg, "control")
    if properties:
        send_properties(rec, path, meta)
    known_states = machine_states()
    rr.log("machine/state", state_configuration(known_states), static=True, recording=rec)
    rr.log("force/newtons", rr.SeriesLines(names="clamping force", colors=[0x1E88E5FF]),
           static=True, recording=rec)
    rr.log("force/attempts", rr.SeriesPoints(names="attempt (peak force)", markers="diamond",
                                             marker_sizes=6.0), static=True, recording=rec)
    rr.log("camera/image/mask", rr.AnnotationContext([(0, "background", (0, 0, 0, 0)),
                                                      (1, "tender leaf", MASK_FILL),
                                                      (2, "tender leaf (outline)", MASK_OUTLINE)]),
           static=True, recording=rec)
    log_styles(rec)
    rr.log("camera/image/picks", rr.Points2D.from_fields(colors=[0xFF1744FF], radii=3.0), static=True,
           recording=rec)
    thresholds = {}
    for name, key, colour in (("clamp target", "clamp_force_n", 0xE53935FF),
                              ("release", "release_force_n", 0x43A047FF)):
        if isinstance(ctl.get(key), (int, float)):
            thresholds[key] = float(ctl[key])
            rr.log(f"force/{key}", rr.SeriesLines(names=f"{name} {ctl[key]} N", colors=[colour]),
                   static=True, recording=rec)
    force, motors = _Bulk(rec, "force", reader.skip), _Bulk(rec, "motors", reader.skip)
    images, dets = _Images(rec, max_fps, footer), _Detections(rec)
    events, attempts = _TextRows(rec, "events"), _TextRows(rec, "attempts")
    lazy = _Masks(rec, cfg, masks)
    chosen = Attempts(rec, cfg)
    topics_out = {v: k for k, v in OUTPUT_TOPICS.items()}
    seen_states: list[str] = []
    bulk = {INPUT_TOPICS[b.kind]: b for b in (force, motors)}
    bulk_topics = {*bulk, IMAGE_TOPIC, DETECTIONS_TOPIC}
    try:
        # frames and detections come undecoded too: decoding them here rather than on the
        # reader's thread balances the two threads (the reader was the slower one)
        for batch in reader.batches(bulk=bulk_topics, progress=progress, skip=frozenset(VIEWER_TOPICS)):
            for topic, bodies in batch.bulk.items():
                stats.messages += len(bodies)
                if topic in bulk:
                    bulk[topic].extend(bodies)
                elif topic == IMAGE_TOPIC:
                    for body in bodies:
                        try:
                            fmt, data, t_ns = decode_image(body, copy=False)
                            if not len(data) or not fmt:
                                raise ValueError("empty image (no data or no format)")
                        except ValueError as e:
                            reader.skip(topic, None, str(e))
                            continue
                        t_ns -= offset
                        images.add(t_ns, data, fmt)
                        lazy.frame(t_ns, fmt, data)
                        chosen.frame(t_ns, fmt, data)
                        stats.frames += 1
                else:
                    for seq, frame_t, boxes, picks in dets.extend(bodies, reader.skip):
                        lazy.detected(seq, frame_t)
                        chosen.detections(seq, frame_t, boxes, picks)
            for m in batch.messages:
                stats.messages += 1
                d = m.data
                topic = m.topic
                if topic in topics_out:
                    kind = topics_out[topic]
                    t = d["t_ns"]
                    if kind == "transition":
                        stats.transitions += 1
                        if not d.get("internal"):
                            _t(rec, t)
                            rr.log("machine/state", rr.StateChange(state=d["dest"]), recording=rec)
                            if d["dest"] not in seen_states:
                                seen_states.append(d["dest"])
                        lazy.transition(d)
                        events.add(t, f"{d['source']} -> {d['dest']} on {d['trigger']}: {d.get('why', '')}", "INFO")
                    elif kind == "attempt":
                        stats.attempts += 1
                        outcome = str(d.get("outcome"))
                        attempts.add(t, f"attempt {d.get('attempt')}: {outcome}"
                                     + (f" ({d['detail']})" if d.get("detail") else ""),
                                     "INFO" if outcome == "success" else "WARN")
                        peak = d.get("peak_force_n") or d.get("clamp_force_n") or 0.0
                        _t(rec, t)
                        rr.log("force/attempts", rr.Scalars(float(peak)),
                               rr.SeriesPoints(colors=[OUTCOME_COLOURS.get(outcome, 0x212121FF)],
                                               names=f"attempt {d.get('attempt')}: {outcome}"), recording=rec)
                        chosen.attempt(d)
                        if masks == "attempts":  # the chosen frame's mask stays up for the attempt
                            rr.log("camera/image/mask", rr.Clear(recursive=False), recording=rec)
                    elif kind == "error":
                        events.add(t, f"error in {d.get('where')}: {d.get('error')}", "ERROR")
                    else:
                        if kind == "positioner":
                            chosen.positioner(d)
                        events.add(t, f"{kind}: {_fields(d)}", "DEBUG")
                elif topic == DEFAULT_INPUT_TOPIC:
                    events.add(d["t_ns"], f"input {d.get('kind')}: {_fields(d)}",
                               "INFO" if d.get("kind") == "start" else "WARN")
    finally:
        lazy.close()
        images.wait()  # no wait for Rerun's sink left running, whatever ended the loop
    for b in (force, motors, images, dets, events, attempts):
        b.flush()
    images.wait()
    stats.force_samples, stats.motor_samples = force.count, motors.count
    stats.frames_recorded = images.sent
    if force.first_t is not None:
        for key, v in thresholds.items():
            c = _Columns(rec, f"force/{key}", False)
            c.add(force.first_t, 0, v)
            c.add(force.last_t, 0, v)
            c.flush()
    extra = [s for s in seen_states if s not in known_states]
    if extra:  # a log with states this machine does not have: label them too
        rr.log("machine/state", state_configuration(known_states + extra), static=True, recording=rec)
    stats.states = seen_states
    stats.masks = lazy.count
    stats.problems = list(reader.problems) + stats.problems + lazy.problems
    return stats


def _media(fmt: str) -> str:
    return {"jpeg": "image/jpeg", "jpg": "image/jpeg", "png": "image/png"}.get(fmt.lower(), f"image/{fmt}")
