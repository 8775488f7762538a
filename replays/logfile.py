"""Defensive streaming reader for teapluck MCAP logs.

Why not ``mcap.stream_reader.StreamReader``: it raises on the first bad chunk
CRC and stops, so one flipped byte would hide the rest of a field run. This
reader walks the MCAP records itself (opcode, u64 length, body), in file
order -- which is the core's dispatch order for inputs and outputs -- one
record at a time, so a log of any length is read in bounded memory, and:

* a **truncated** file yields everything before the cut, including the intact
  prefix of the chunk that was being written (zstd streams decompress
  incrementally);
* a **corrupted chunk** (bad CRC, undecompressable, malformed records) is
  skipped and reported with how many messages it held (from the message
  index records that follow it); reading continues with the next record, and
  a damaged record *length* is recovered from by scanning for the next
  plausible chunk header;
* a log of a **newer log-format version** is read anyway, with a problem
  saying so: whatever this version understands is returned.

Everything that could not be read is described in :attr:`LogReader.problems`
(never silently dropped); a non-empty list means "something was lost or
skipped", and the CLIs exit non-zero on it.
"""
from __future__ import annotations

import json
import os
import queue
import stat
import struct
import threading
from collections import Counter, OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator

import numpy as np

try:  # ISA-L's CRC-32 (same polynomial as zlib's) runs ~20x faster: the
    # largest single cost of reading a log with camera frames (2.3 GB for 10 min)
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - a platform without isal wheels
    from zlib import crc32 as _crc32

from teapluck.runtime.recorder import LOG_FORMAT_VERSION
from teapluck.vocab.topics import IMAGE_TOPIC, METADATA_NAME
from teapluck.vocab.errors import LogError
from teapluck.vocab.schemas import CHANNEL_ENCODINGS, validate

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 7, 0x0C, 0x0F
KNOWN_OPCODES = set(range(1, 0x10))
MAX_RECORD = 1 << 31  # no teapluck record is near this; a longer length is damage
CACHE_DROP_BYTES = 32 << 20  # the walk lets go of the log's cached pages this far behind it (_drop_cached)

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")

Progress = Callable[[int, int], None]
"""``progress(bytes_read, file_size)``: called now and then while reading."""


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a file"


def open_log(path: str | Path) -> "LogReader":
    """A reader of a teapluck log, its metadata read: :class:`LogError` for
    a file that is not one (not MCAP, or an MCAP without teapluck's
    metadata record -- another program's log)."""
    r = LogReader(path)
    r.read_metadata()
    cut_short = any("truncated" in p for p in r.problems)  # a log cut before its metadata: say that
    if not r.has_metadata and not cut_short:
        raise LogError(f"{r.path}: not a teapluck log (no teapluck metadata)")
    return r


@dataclass(frozen=True, slots=True)
class LogMessage:
    topic: str
    log_time: int
    data: Any  # dict for JSON channels; (format, bytes, t_ns) for images


@dataclass(frozen=True, slots=True)
class _Channel:
    id: int
    topic: str
    encoding: str


class _Damage(Exception):
    """A record's body could not be parsed."""


class LogReader:
    """Iterate a log's messages in file order; metadata on the way.

    Usage::

        r = LogReader("run.mcap")
        for m in r.messages(): ...
        r.metadata, r.problems, r.count, r.complete

    ``problems`` lists what was lost or skipped during the last
    :meth:`messages` pass (and a newer-version warning).
    """

    def __init__(self, path: str | Path, *, validate_crcs: bool = True) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise LogError(f"{self.path}: no such file")
        if self.path.is_dir():
            raise LogError(f"{self.path}: is a directory, not a log")
        try:
            mode = self.path.stat().st_mode
        except OSError as e:
            raise LogError(f"{self.path}: cannot read: {e.strerror}") from e
        if not stat.S_ISREG(mode):  # a FIFO or a device would block the open or the reads, or never end
            raise LogError(f"{self.path}: not a regular file ({_file_kind(mode)}); copy the log to a file first")
        try:
            with open(self.path, "rb") as fh:
                # asked before anything is read: the reads below (and the probes) bring pages in
                self._uncached = _mostly_uncached(fh)
                magic = fh.read(8)
                fh.seek(0, 2)
                end = fh.tell()
                fh.seek(max(8, end - 8))
                self._has_tail = end >= 16 and fh.read(8) == MAGIC
        except OSError as e:
            raise LogError(f"{self.path}: cannot read: {e.strerror}") from e
        if magic != MAGIC:
            raise LogError(f"{self.path}: not an MCAP file (bad magic bytes)")
        self.size = self.path.stat().st_size
        self.validate_crcs = validate_crcs
        self.metadata: dict[str, Any] = {}
        self.has_metadata = False  # a ``teapluck`` metadata record was found (even a damaged one)
        self.records = 0  # message records met in the last pass, whatever their topic
        self.format_version = 0
        self.problems: list[str] = []
        self.count = 0
        self.lost = 0  # messages known to be lost (from the message indexes of bad chunks)
        self.complete = False
        self._channels: dict[int, _Channel] = {}
        self._skipped: dict[str, list[Any]] = {}
        self._raw: frozenset[str] | set[str] = frozenset()
        self._zstd: Any = None

    @property
    def time_offset_ns(self) -> int:
        """What the log adds to the core's clock for its log times and
        protobuf timestamps (the run's wall-clock start; 0 in older logs)."""
        v = self.metadata.get("time_offset_ns", 0)
        return v if isinstance(v, int) and not isinstance(v, bool) else 0

    @property
    def newer_version(self) -> bool:
        return self.format_version > LOG_FORMAT_VERSION

    def read_metadata(self) -> dict[str, Any]:
        """Read just far enough to get the ``teapluck`` metadata record (it
        comes right after the header); ``{}`` if the log has none."""
        for _ in self.messages(stop_after_metadata=True):
            pass
        return self.metadata

    # -- the walk ---------------------------------------------------------
    def messages(self, topics: set[str] | None = None, *, stop_after_metadata: bool = False,
                 progress: Progress | None = None, raw: frozenset[str] | set[str] = frozenset()
                 ) -> Iterator[LogMessage]:
        """Messages in file order (optionally only ``topics``). Damage is
        recorded in :attr:`problems` and skipped over. Messages on ``raw``
        topics are yielded undecoded (``data`` is the message's bytes), for
        callers that decode many at once faster than one by one."""
        self._raw = raw
        self._start()
        for unit in self._units(stop_after_metadata, progress):
            kind = unit[0]
            if kind == "recs":
                yield from self._inner(unit[1], topics)
            elif kind == "chunk":
                yield from self._inner(_split(unit[1], strict=True), topics)
            elif kind == "call":
                unit[1]()
        self._finish(progress, whole=not stop_after_metadata)

    def batches(self, *, bulk: frozenset[str] | set[str] = frozenset(), progress: Progress | None = None,
                prefetch: bool = True, skip: frozenset[str] | set[str] = frozenset()) -> Iterator[Batch]:
        """The same messages as :meth:`messages` (same damage handling and
        :attr:`problems`), a chunk at a time, for bulk consumers: messages on
        ``bulk`` topics come undecoded in :attr:`Batch.bulk` (per topic, in
        file order; bytes-like, mostly views into the chunk), the others
        decoded in :attr:`Batch.messages` (in file order; image data are
        zero-copy views). Decoding bulk bodies is the caller's job, and so
        are their decoding problems.

        With ``prefetch`` the whole walk -- reading, decompressing,
        CRC-checking and splitting the chunks into batches -- runs on a worker
        thread a few chunks ahead of the caller (bounded memory): zstd, crc32
        and file reads release the GIL, and the caller's own work (handing
        batches to Rerun) overlaps them. The reader's state (:attr:`problems`,
        :attr:`count`, channels) is only touched by that thread until the
        iteration ends; ``progress`` is called on the caller's thread.
        Messages on ``skip`` topics are counted but not handed out."""
        self._raw = frozenset()
        self._start()
        items = self._batch_items(bulk, frozenset(skip))
        if prefetch:
            items = _prefetch(items, PREFETCH_UNITS)
        try:
            for item in items:
                if isinstance(item, Batch):
                    yield item
                elif progress is not None:
                    progress(item, self.size)
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()
        self._finish(progress)

    def _batch_items(self, bulk: frozenset[str] | set[str], skip: frozenset[str] = frozenset()
                     ) -> Iterator[Batch | int]:
        """:meth:`batches`' work: batches, and the bytes read so far (ints,
        for the progress callback) now and then."""
        for unit in self._units(False, None):
            kind = unit[0]
            if kind == "chunk":
                b = self._chunk_batch(unit[1], unit[2], unit[3], unit[4], bulk, skip)
            elif kind == "recs":
                b = self._recs_batch(unit[1], bulk, skip)
            else:
                if kind == "pos":
                    yield unit[1]
                else:
                    unit[1]()
                continue
            if b.messages or b.bulk:
                yield b

    def _start(self) -> None:
        self.problems, self.count, self.lost, self.complete = [], 0, 0, False
        self.records = 0
        self._channels = {}
        self._unknown: Counter[int] = Counter()
        self._skipped: dict[str, list[Any]] = {}
        self._summary_tried = False

    def skip(self, topic: str, log_time: int | None, why: str) -> None:
        """Count a message that could not be used: each topic is named once in
        :attr:`problems`, with its first bad message and how many there were."""
        got = self._skipped.get(topic)
        if got is None:
            at = "" if log_time is None else f" at t={log_time / 1e9:.6f} s"
            got = self._skipped[topic] = [0, len(self.problems), f"bad message on {topic}{at} skipped: {why}"]
            self.problems.append(got[2])
        got[0] += 1
        if got[0] > 1 and got[1] < len(self.problems):
            self.problems[got[1]] = f"{got[2]} ({got[0]} bad messages on this topic in all)"

    def _finish(self, progress: Progress | None, whole: bool = True) -> None:
        if whole and not self.records and not self.lost and not self.problems:
            self._problem("the log holds no messages (the run recorded nothing)")
        if self._unknown:
            n = sum(self._unknown.values())
            self._problem(f"{n} messages on channels whose definition was lost were skipped")
        if progress is not None:
            progress(self.size, self.size)

    def _units(self, stop_after_metadata: bool, progress: Progress | None) -> Iterator[tuple[Any, ...]]:
        """The file walk, as units the consumers apply in order:
        ``("recs", [(op, body), ...])`` -- records to interpret;
        ``("chunk", raw, cids, offsets, ends)`` -- a chunk whose message
        indexes account for every byte of its records (so they need no
        record-by-record walk); ``("call", fn)`` -- a state change or a
        problem, applied in file order; ``("pos", bytes_read)`` -- progress.
        It touches no consumer state itself, so it can run on a worker thread
        (:meth:`batches`)."""
        call = self._call
        with open(self.path, "rb") as fh:
            fh.seek(8)
            pos, next_report = 8, 0
            # the file's pages before ``dropped`` have left the page cache (_drop_cached); a log
            # mostly cached already stays so (a second look at it reads it from memory)
            dropped = 0 if self._uncached else self.size
            while True:
                if pos >= next_report:
                    if progress is not None:
                        progress(pos, self.size)
                    else:
                        yield ("pos", pos)
                    next_report = pos + (4 << 20)
                head = fh.read(9)
                if len(head) < 9:
                    yield call(self._truncated_at_end)
                    break
                op, length = _REC.unpack(head)
                sane = op in KNOWN_OPCODES and length <= MAX_RECORD
                if sane and pos + 9 + length > self.size and not self._has_tail:
                    # the file ends inside this record: recover a chunk's intact prefix
                    if op == OP_CHUNK:
                        recs = self._truncated_chunk(fh)
                        if recs:
                            yield ("recs", recs)
                    at = pos
                    yield call(lambda: self._problem(f"log is truncated (cut inside the record at byte {at}); "
                                                     f"{self.count} messages before the cut were read"))
                    break
                if not sane or pos + 9 + length > self.size:
                    new = self._resync(fh, pos + 1)
                    if new is None:
                        yield call(self._problem, f"damaged record at byte {pos} (opcode {op:#x}, length "
                                   f"{length}); nothing readable after it: {self.size - pos} bytes skipped")
                        break
                    yield call(self._problem, f"damaged record at byte {pos}: skipped {new - pos} bytes to the "
                               f"next chunk at byte {new}")
                    pos = new
                    fh.seek(pos)
                    continue
                body = fh.read(length)
                at, pos = pos, pos + 9 + length
                if pos - dropped >= CACHE_DROP_BYTES:  # never, for a log left cached (dropped = size)
                    dropped = _drop_cached(fh, dropped, pos)
                if stop_after_metadata and op in (OP_CHUNK, OP_MESSAGE):
                    return  # the recorder writes its metadata before any data
                if op == OP_CHUNK:
                    try:
                        raw = self._chunk_data(body)
                    except _Damage as e:
                        yield call(self._bad_chunk, at, body, str(e), self._read_indexes(fh))
                        pos = fh.tell()
                        continue
                    indexes = self._read_indexes(fh)
                    pos = fh.tell()
                    tiled = _tiling(raw, indexes)
                    if tiled is not None:
                        yield ("chunk", raw, *tiled)
                        continue
                    try:
                        recs = _split(raw, strict=True)
                    except _Damage as e:
                        yield call(self._bad_chunk, at, body, str(e), indexes)
                        continue
                    yield ("recs", recs)
                elif op == OP_METADATA:
                    if stop_after_metadata:
                        self._metadata_record(body)
                        if self.metadata:
                            return
                    else:
                        yield call(self._metadata_record, body)
                elif op in (OP_CHANNEL, OP_MESSAGE, OP_SCHEMA):
                    yield ("recs", [(op, body)])
                elif op in (OP_DATA_END, OP_FOOTER):
                    yield call(setattr, self, "complete", True)
                    break  # the summary section repeats what the data had

    @staticmethod
    def _call(fn: Callable[..., Any], *args: Any) -> tuple[str, Callable[[], Any]]:
        return ("call", (lambda: fn(*args)) if args else fn)

    def _truncated_at_end(self) -> None:
        if not self.complete:
            self._problem(f"log is truncated (no end record) after {self.count} messages")

    # -- records ---------------------------------------------------------------
    def _chunk_data(self, body: bytes) -> bytes:
        """A chunk's decompressed, CRC-checked records."""
        try:
            _s, _e, usize, crc = _CHUNK_HEAD.unpack_from(body, 0)
            comp, off = _string(body, 28)
            (rlen,) = _U64.unpack_from(body, off)
            off += 8
            data = memoryview(body)[off:off + rlen]
            if len(data) != rlen:
                raise _Damage("chunk shorter than its records length")
            if comp == "zstd":
                if self._zstd is None:  # one context per reader (a walk runs on one thread at a time)
                    import zstandard

                    self._zstd = zstandard.ZstdDecompressor()
                raw = self._zstd.decompress(data, max_output_size=usize)
            elif comp == "":
                raw = bytes(data)
            elif comp == "lz4":
                import lz4.frame

                raw = lz4.frame.decompress(data)
            else:
                raise _Damage(f"unknown chunk compression {comp!r}")
        except _Damage:
            raise
        except Exception as e:  # struct, zstd, lz4 errors: all mean a damaged chunk
            raise _Damage(f"cannot decompress: {e}") from e
        if len(raw) != usize:
            raise _Damage(f"decompressed to {len(raw)} bytes, expected {usize}")
        if self.validate_crcs and crc and _crc32(raw) != crc:
            raise _Damage("CRC mismatch")
        return raw

    def _read_indexes(self, fh: BinaryIO) -> list[bytes]:
        """The message index records right after a chunk (leaves ``fh``
        after them; anything else is left for the walk)."""
        out: list[bytes] = []
        while True:
            here = fh.tell()
            head = fh.read(9)
            if len(head) < 9:
                fh.seek(here)
                break
            op, length = _REC.unpack(head)
            if op != OP_MESSAGE_INDEX or here + 9 + length > self.size:
                fh.seek(here)
                break
            b = fh.read(length)
            if len(b) != length:
                fh.seek(here)
                break
            out.append(b)
        return out

    def _known(self, cid: int) -> _Channel | None:
        ch = self._channels.get(cid)
        if ch is None and not self._summary_tried:
            self._summary_tried = True
            for c in self._summary_channels():
                self._channels.setdefault(c.id, c)
            ch = self._channels.get(cid)
        return ch

    def _chunk_batch(self, raw: bytes, cids: Any, offs: Any, ends: Any, bulk: frozenset[str] | set[str],
                     skip: frozenset[str] = frozenset()) -> Batch:
        """A tiled chunk: bulk topics' bodies sliced out with the message
        index's offsets (no record walk; views, no copies); the rest decoded
        one by one."""
        b = Batch([], {})
        other = None
        mv = memoryview(raw)
        self.records += len(cids)  # those not bulk are counted again by _inner: only zero matters
        for cid in set(cids.tolist()):
            ch = self._known(cid)
            sel = cids == cid
            if ch is None:
                self._unknown[cid] += int(sel.sum())
            elif ch.topic in bulk and ch.encoding == CHANNEL_ENCODINGS.get(ch.topic, ch.encoding):
                s, e = (offs[sel] + 31).tolist(), ends[sel].tolist()
                b.bulk.setdefault(ch.topic, []).extend([mv[i:j] for i, j in zip(s, e)])
                self.count += len(s)
            elif ch.topic in skip:
                self.count += int(sel.sum())
            else:
                continue
            other = sel if other is None else other | sel
        keep = range(len(offs)) if other is None else np.flatnonzero(~other).tolist()
        if len(keep):
            o, e = offs.tolist(), ends.tolist()
            b.messages = list(self._inner([(OP_MESSAGE, mv[o[i] + 9:e[i]]) for i in keep], None, copy=False))
        return b

    def _recs_batch(self, recs: list[tuple[int, Any]], bulk: frozenset[str] | set[str],
                    skip: frozenset[str] = frozenset()) -> Batch:
        b = Batch([], {})
        if not bulk and not skip:
            b.messages = list(self._inner(recs, None, copy=False))
            return b
        rest: list[tuple[int, Any]] = []
        for op, body in recs:
            if op == OP_CHANNEL:  # defines a channel for the records after it
                b.messages += self._inner(rest + [(op, body)], None, copy=False)
                rest = []
                continue
            if op == OP_MESSAGE and len(body) >= 22:
                ch = self._channels.get(_U16.unpack_from(body, 0)[0])
                if ch is not None and ch.topic in bulk and ch.encoding == CHANNEL_ENCODINGS.get(ch.topic, ch.encoding):
                    b.bulk.setdefault(ch.topic, []).append(bytes(body[22:]))
                    self.count += 1
                    self.records += 1
                    continue
                if ch is not None and ch.topic in skip:
                    self.count += 1
                    continue
            rest.append((op, body))
        b.messages += self._inner(rest, None, copy=False)
        return b

    def _inner(self, recs: list[tuple[int, Any]], topics: set[str] | None, copy: bool = True
               ) -> Iterator[LogMessage]:
        chans = self._channels
        for op, body in recs:
            if op == OP_MESSAGE:
                self.records += 1
                try:
                    cid, _seq, log_time, _pub = _MSG.unpack_from(body, 0)
                except struct.error:
                    self._problem("a message record too short to read was skipped")
                    continue
                ch = chans.get(cid)
                if ch is None:
                    ch = self._known(cid)
                if ch is None:
                    self._unknown[cid] += 1
                    continue
                if topics is not None and ch.topic not in topics:
                    continue
                if ch.topic in self._raw:
                    self.count += 1
                    yield LogMessage(ch.topic, log_time, body[22:])
                    continue
                try:
                    data = _decode(ch, body[22:], copy)
                except ValueError as e:
                    self.skip(ch.topic, log_time - self.time_offset_ns, str(e))  # the core's clock, as in the payloads
                    continue
                self.count += 1
                yield LogMessage(ch.topic, log_time, data)
            elif op == OP_CHANNEL:
                try:
                    cid = _U16.unpack_from(body, 0)[0]
                    topic, off = _string(body, 4)
                    enc, _ = _string(body, off)
                except (struct.error, UnicodeDecodeError) as e:
                    self._problem(f"unreadable channel record skipped: {e}")
                    continue
                chans[cid] = _Channel(cid, topic, enc)

    def _summary_channels(self) -> list[_Channel]:
        """Channel definitions from the summary section (when the chunk that
        held them is damaged): only a complete file has one."""
        if not self._has_tail:
            return []
        out: list[_Channel] = []
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.size - 8 - 29)
                op, _len = _REC.unpack(fh.read(9))
                (start,) = _U64.unpack(fh.read(8))
                if op != OP_FOOTER or not 8 < start < self.size:
                    return []
                fh.seek(start)
                raw = fh.read(self.size - 8 - 29 - start)
            for op, body in _split(raw, strict=False):
                if op == OP_CHANNEL:
                    cid = _U16.unpack_from(body, 0)[0]
                    topic, off = _string(body, 4)
                    enc, _ = _string(body, off)
                    out.append(_Channel(cid, topic, enc))
        except (OSError, struct.error, UnicodeDecodeError):
            return []
        return out

    def _metadata_record(self, body: bytes) -> None:
        try:
            name, off = _string(body, 0)
            if name != METADATA_NAME:
                return
            self.has_metadata = True
            meta = _map(body, off)
        except (struct.error, UnicodeDecodeError) as e:
            self._problem(f"the teapluck metadata record is damaged ({e}); configuration unknown")
            return
        out: dict[str, Any] = {}
        for k, v in meta.items():
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
        self.metadata = out
        for why in _metadata_problems(out):
            self._problem(f"metadata: {why}")
        try:
            self.format_version = int(out.get("log_format_version", 0) or 0)
        except (TypeError, ValueError):
            self.format_version = 0
        if self.newer_version:
            self._problem(f"written with log-format version {self.format_version}; this teapluck reads "
                          f"version {LOG_FORMAT_VERSION}: only what this version understands is used "
                          f"(upgrade teapluck for the rest)")

    def _bad_chunk(self, at: int, body: bytes, why: str, indexes: list[bytes]) -> None:
        """Report a damaged chunk, counting its messages from the message
        index records that followed it."""
        lost: Counter[int] = Counter()
        for b in indexes:
            try:
                cid = _U16.unpack_from(b, 0)[0]
                (n,) = _U32.unpack_from(b, 2)
                lost[cid] += n // 16
            except struct.error:
                pass
        try:
            t0, t1 = _CHUNK_HEAD.unpack_from(body, 0)[:2]
            span = f" (t={t0 / 1e9:.3f}..{t1 / 1e9:.3f} s)"
        except struct.error:
            span = ""
        if lost:
            total = sum(lost.values())
            self.lost += total
            per = ", ".join(f"{self._channels[c].topic if c in self._channels else f'channel {c}'}: {n}"
                            for c, n in sorted(lost.items()))
            what = f"{total} messages lost ({per})"
        else:
            what = "its messages were lost (count unknown)"
        self._problem(f"damaged chunk at byte {at}{span}: {why}; skipped, {what}")

    def _truncated_chunk(self, fh: BinaryIO) -> list[tuple[int, Any]]:
        body = fh.read()
        try:
            comp, off = _string(body, 28)
            off += 8
            data = body[off:]
            if comp == "zstd":
                import zstandard

                dobj = zstandard.ZstdDecompressor().decompressobj()
                try:
                    raw = dobj.decompress(data)
                except zstandard.ZstdError:
                    raw = b""
            elif comp == "":
                raw = data
            else:
                return []
        except (struct.error, UnicodeDecodeError):
            return []
        return _split(raw, strict=False)

    def _resync(self, fh: BinaryIO, start: int) -> int | None:
        """The offset of the next plausible chunk record at or after ``start``."""
        block = 1 << 22
        pos = start
        while pos < self.size:
            fh.seek(pos)
            buf = fh.read(block + 64)
            i = buf.find(b"\x06")
            while 0 <= i < block:
                if i + 9 <= len(buf):
                    length = _U64.unpack_from(buf, i + 1)[0]
                    if pos + i + 9 + length <= self.size and length <= MAX_RECORD:
                        fh.seek(pos + i + 9)
                        if _plausible_chunk(fh.read(64), length):
                            return pos + i
                i = buf.find(b"\x06", i + 1)
            pos += block
        return None

    def _problem(self, text: str) -> None:
        self.problems.append(text)


_CACHE_STATE: OrderedDict[tuple[int, int, int, int], bool] = OrderedDict()  # (dev, inode, size, mtime) -> uncached


def _mostly_uncached(fh: BinaryIO, probes: int = 32) -> bool:
    """Whether most of the file is not in the page cache: one byte read
    without waiting for the disk (``RWF_NOWAIT``) at each of ``probes``
    places spread over it. ``False`` where that cannot be asked.

    The answer is kept for the file (while it is unchanged) for the rest of
    the process: asking starts the kernel's readahead at the probes, and a
    second reader of the same log (the CLI reads the metadata with one,
    converts with another) would otherwise find it cached by the first."""
    st = os.fstat(fh.fileno())
    if st.st_size < CACHE_DROP_BYTES or not (hasattr(os, "preadv") and hasattr(os, "RWF_NOWAIT")):
        return False
    key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    if key in _CACHE_STATE:
        _CACHE_STATE.move_to_end(key)
        return _CACHE_STATE[key]
    uncached = _probe_uncached(fh, st.st_size, probes)
    _CACHE_STATE[key] = uncached
    while len(_CACHE_STATE) > 64:
        _CACHE_STATE.popitem(last=False)
    return uncached


def _probe_uncached(fh: BinaryIO, size: int, probes: int) -> bool:
    missing = 0
    one = bytearray(1)
    for k in range(probes):
        at = (size * k // probes) & ~4095
        try:
            os.preadv(fh.fileno(), [one], at, os.RWF_NOWAIT)
        except BlockingIOError:
            missing += 1
        except OSError:  # a file system or kernel without RWF_NOWAIT reads
            return False
    return missing * 2 > probes


def _drop_cached(fh: BinaryIO, start: int, end: int) -> int:
    """Tell the kernel that the log's bytes ``start:end`` will not be read
    again (``POSIX_FADV_DONTNEED``); returns where the next drop starts.

    Why: a log is read once, front to back, and on this project's reference
    machine (a VM whose host takes freed memory back) filling the page
    cache with a log that was not in it cost more than all the rest of
    reading it -- converting a 10-minute log (2.3 GB) just evicted from the
    cache took 8.5-11.0 s with 5.8-8.8 s of system CPU, against 6.2-6.8 s
    when it was cached. Dropping the pages already read lets the kernel
    reuse them for the pages read next, which are then as cheap: 6.2-6.5 s
    from a cold cache against 9.3-9.6 s without the drop, interleaved
    (``docs/guide.md`` section 10). Only for a
    log that was mostly not cached when the reader opened it
    (:func:`_mostly_uncached`): one that was is left there, so looking at a
    log twice reads it from memory the second time. Where there is no
    ``posix_fadvise`` this does nothing."""
    try:
        os.posix_fadvise(fh.fileno(), start, end - start, os.POSIX_FADV_DONTNEED)
    except (AttributeError, OSError):  # not POSIX (Windows), or a file system that refuses advice
        pass
    return end


def _plausible_chunk(head: bytes, length: int) -> bool:
    """Does ``head`` (the first bytes of a record body) read as a chunk header
    consistent with the record ``length``?"""
    try:
        t0, t1, usize, _crc = _CHUNK_HEAD.unpack_from(head, 0)
        (clen,) = _U32.unpack_from(head, 28)
        if clen > 8:
            return False
        comp = head[32:32 + clen].decode()
        (rlen,) = _U64.unpack_from(head, 32 + clen)
    except (struct.error, UnicodeDecodeError):
        return False
    if comp not in ("", "zstd", "lz4") or t0 > t1 or usize > MAX_RECORD:
        return False
    expect = 8 + 8 + 8 + 4 + 4 + clen + 8 + rlen
    return expect == length


def _split(raw: bytes, strict: bool) -> list[tuple[int, bytes]]:
    """The records inside a decompressed chunk. ``strict``: a record running
    past the end is damage; otherwise (a truncated chunk) it is dropped."""
    out: list[tuple[int, bytes]] = []
    mv = memoryview(raw)
    off, n = 0, len(raw)
    unpack = _REC.unpack_from
    while off < n:
        if off + 9 > n:
            if strict:
                raise _Damage("a record inside the chunk is cut short")
            break
        op, length = unpack(raw, off)
        end = off + 9 + length
        if end > n or op not in KNOWN_OPCODES:
            if strict:
                raise _Damage(f"malformed record inside the chunk at {off}")
            break
        if op == OP_MESSAGE or op == OP_CHANNEL:
            out.append((op, mv[off + 9:end]))
        off = end
    return out


def _string(b: Any, off: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(b, off)
    off += 4
    s = bytes(b[off:off + n])
    if len(s) != n:
        raise struct.error("string runs past the record")
    return s.decode(), off + n


def _map(b: Any, off: int) -> dict[str, str]:
    (n,) = _U32.unpack_from(b, off)
    off += 4
    end = off + n
    out: dict[str, str] = {}
    while off < end:
        k, off = _string(b, off)
        v, off = _string(b, off)
        out[k] = v
    return out


def _metadata_problems(meta: dict[str, Any]) -> list[str]:
    """What is wrong with the shape of a ``teapluck`` metadata record (the
    configuration's values are checked where a configuration is built)."""
    out = []
    cfg = meta.get("config")
    if "config" not in meta:
        out.append("no configuration (key 'config')")
    elif not isinstance(cfg, dict):
        out.append(f"the configuration is {type(cfg).__name__}, not a table")
    else:
        out += [f"configuration section [{k}] is {type(v).__name__}, not a table"
                for k, v in cfg.items() if not isinstance(v, dict)]
    return out


def refuse_json_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")  # the recorder never writes NaN or Infinity


def loads(data: Any) -> Any:
    """A JSON message body as Python values: ``ValueError`` for bytes that
    are not JSON (including ``NaN``/``Infinity``, nesting too deep to read)."""
    try:
        return json.loads(bytes(data), parse_constant=refuse_json_constant)
    except RecursionError:
        raise ValueError("bad JSON: nested too deeply") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"bad JSON: {e}") from None


def check_fields(topic: str, obj: Any) -> None:
    """``ValueError`` naming the field if ``obj`` does not fit ``topic``'s
    schema (:mod:`teapluck.vocab.schemas`); other topics pass."""
    validate(topic, obj)


def _decode(ch: _Channel, data: Any, copy: bool = True) -> Any:
    want = CHANNEL_ENCODINGS.get(ch.topic)
    if want is not None and ch.encoding != want:
        raise ValueError(f"the channel's message encoding is {ch.encoding!r}, not {want!r}")
    if ch.encoding == "json":
        obj = loads(data)
        validate(ch.topic, obj)
        return obj
    if ch.topic == IMAGE_TOPIC:
        fmt, blob, t_ns = decode_image(data, copy)
        if not len(blob) or not fmt:
            raise ValueError("empty image (no data or no format)")
        return (fmt, blob, t_ns)
    return bytes(data)


def decode_image(data: Any, copy: bool = True) -> tuple[str, Any, int]:
    """A ``/camera/image`` message body (``foxglove.CompressedImage``) as
    ``(format, encoded bytes, t_ns)`` -- with ``copy=False`` the bytes are a
    view into ``data`` when they can be; ``ValueError`` if it is not one."""
    fast = _compressed_image(data)
    if fast is not None:
        fmt, blob, t_ns = fast
        return (fmt, bytes(blob) if copy else blob, t_ns)
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    msg = CompressedImage()
    try:
        msg.ParseFromString(bytes(data))
    except Exception as e:
        raise ValueError(f"bad CompressedImage: {e}") from e
    return (msg.format, msg.data, msg.timestamp.ToNanoseconds())


@dataclass(slots=True)
class Batch:
    """The messages of one chunk (or a few loose records), from
    :meth:`LogReader.batches`."""
    messages: list[LogMessage]  # decoded, in file order
    bulk: dict[str, list[Any]]  # topic -> undecoded message bodies (bytes-like), in file order


PREFETCH_UNITS = 8  # batches (a ~1 MB chunk each) made ahead of the consumer


def _tiling(raw: bytes, indexes: list[bytes]) -> tuple[Any, Any, Any] | None:
    """``(channel ids, offsets, ends)`` of every message record of a chunk,
    in file order, from its message index records -- but only when they
    account for every byte of the records exactly (each indexed offset holds
    a message record of the indexed channel, back to back from 0 to the
    end); otherwise ``None`` and the chunk is walked record by record."""
    if not indexes:
        return None
    try:
        cid_parts, off_parts = [], []
        for b in indexes:
            cid = _U16.unpack_from(b, 0)[0]
            (n,) = _U32.unpack_from(b, 2)
            if n % 16 or 6 + n > len(b):
                return None
            pairs = np.frombuffer(b, "<u8", n // 8, 6)
            off_parts.append(pairs[1::2])
            cid_parts.append(np.full(n // 16, cid, np.int64))
        offs = np.concatenate(off_parts).astype(np.int64)
        cids = np.concatenate(cid_parts)
    except (struct.error, ValueError):
        return None
    size = len(raw)
    if not len(offs) or offs.min() < 0 or offs.max() + 31 > size:
        return None
    if len(off_parts) > 1:
        order = np.argsort(offs, kind="stable")
        offs, cids = offs[order], cids[order]
    buf = np.frombuffer(raw, np.uint8)
    head = buf[offs[:, None] + _HEAD_COLS]  # opcode, length, channel id of each record
    lengths = head[:, 1:9].copy().view("<u8")[:, 0].astype(np.int64)
    ends = offs + 9 + lengths
    if ((head[:, 0] != OP_MESSAGE).any() or offs[0] != 0 or ends[-1] != size or (ends[:-1] != offs[1:]).any()
            or (head[:, 9:11].copy().view("<u2")[:, 0] != cids).any() or (lengths < 22).any()):
        return None
    return cids, offs, ends


_HEAD_COLS = np.arange(11)


def _gather_le(buf: Any, at: Any, width: int) -> Any:
    """Little-endian unsigned ``width``-byte integers at offsets ``at``."""
    out = np.zeros(len(at), np.int64)
    for k in range(width - 1, -1, -1):
        out = (out << 8) | buf[at + k]
    return out


def _prefetch(units: Iterator[Any], depth: int) -> Iterator[Any]:
    """Run the iterator ``units`` on a worker thread, ``depth`` items ahead.
    Closing the returned generator stops the worker."""
    q: queue.Queue[Any] = queue.Queue(depth)
    stop = threading.Event()
    end = object()

    def put(item: Any) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in units:
                if not put(item):
                    return
            put(end)
        except BaseException as e:  # handed to the consumer
            put(_Failed(e))
        finally:
            close = getattr(units, "close", None)
            if close is not None:
                close()

    t = threading.Thread(target=work, name="teapluck-log-reader", daemon=True)
    t.start()

    def gen() -> Iterator[Any]:
        try:
            while True:
                item = q.get()
                if item is end:
                    return
                if isinstance(item, _Failed):
                    raise item.error
                yield item
        finally:
            stop.set()
            t.join()
    return gen()


@dataclass(frozen=True, slots=True)
class _Failed:
    error: BaseException


def _varint(b: Any, i: int) -> tuple[int, int]:
    v = shift = 0
    while True:
        c = b[i]
        i += 1
        v |= (c & 0x7F) << shift
        if c < 0x80:
            return v, i
        shift += 7
        if shift > 63:
            raise IndexError("varint too long")


def _compressed_image(data: Any) -> tuple[str, memoryview, int] | None:
    """A ``foxglove.CompressedImage`` (timestamp = 1, data = 2, format = 3,
    frame_id = 4) read straight from the protobuf wire format, the data as a
    view (no copy); ``None`` on anything unexpected (the caller then uses
    the protobuf library, which has the last word)."""
    mv = memoryview(data)
    n = len(mv)
    i = 0
    fmt, blob, t_ns = "", None, 0
    try:
        while i < n:
            key = mv[i]  # fields 1..4 of wire type 2: one-byte keys (anything else goes to protobuf)
            field, wire = key >> 3, key & 7
            if wire != 2 or key > 0x7F:
                return None
            ln = mv[i + 1]
            i += 2
            if ln > 0x7F:
                ln, i = _varint(mv, i - 1)
            j = i + ln
            if j > n:
                return None
            if field == 1:
                sec = nanos = 0
                k = i
                while k < j:
                    tkey, k = _varint(mv, k)
                    if tkey & 7 != 0:
                        return None
                    v, k = _varint(mv, k)
                    if v >= 1 << 63:
                        v -= 1 << 64
                    if tkey >> 3 == 1:
                        sec = v
                    elif tkey >> 3 == 2:
                        nanos = v
                if k != j:
                    return None
                t_ns = sec * 1_000_000_000 + nanos
            elif field == 2:
                blob = mv[i:j]
            elif field == 3:
                fmt = str(mv[i:j], "utf-8")
            elif field != 4:
                return None
            i = j
    except (IndexError, UnicodeDecodeError):
        return None
    if blob is None or i != n:
        return None
    return fmt, blob, t_ns
