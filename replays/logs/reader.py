"""The log walk: :class:`LogReader` reads a log's records in file order,
one at a time (bounded memory for any length), and hands out messages or
chunk-sized batches; everything that could not be read goes into
:attr:`LogReader.problems`."""
from __future__ import annotations

import stat
import struct
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from teapluck.replays.logs import pagecache
from teapluck.replays.logs.payloads import decode, metadata_problems, metadata_values, wants_raw
from teapluck.replays.logs.prefetch import read_ahead
from teapluck.replays.logs.recovery import chunk_span, lost_by_channel, resync, summary_channels, truncated_chunk
from teapluck.replays.logs.records import (
    KNOWN_OPCODES, MAGIC, MAX_RECORD, MESSAGE_HEAD, MSG, OP_CHANNEL, OP_CHUNK, OP_DATA_END, OP_FOOTER, OP_MESSAGE,
    OP_METADATA, OP_SCHEMA, REC, U16, Batch, Channel, ChunkDecoder, Damage, LogMessage, channel_record, read_indexes, split,
    string, tiling,
)
from teapluck.runtime.recorder import LOG_FORMAT_VERSION
from teapluck.vocab.errors import LogError
from teapluck.vocab.topics import METADATA_NAME

PREFETCH_UNITS = 8  # batches (a ~1 MB chunk each) made ahead of the consumer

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


class LogReader:
    """Iterate a log's messages in file order; metadata on the way.

    Usage::

        r = LogReader("run.mcap")
        for m in r.messages(): ...
        r.metadata, r.problems, r.count, r.complete

    ``problems`` lists what was lost or skipped during the last
    :meth:`messages` pass (and a newer-version warning).
    """

    def __init__(self, path: str | Path, *, validate_crcs: bool = True, drop_cache: bool = False) -> None:
        """``drop_cache``: let go of the log's pages behind the walk when most
        of it was not cached (:mod:`.pagecache`); off by default, as it was not
        measured to pay (``benchmarks/README.md``)."""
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
                self._uncached = drop_cache and pagecache.mostly_uncached(fh)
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
        self._chunk_data = ChunkDecoder(validate_crcs)
        self.metadata: dict[str, Any] = {}
        self.has_metadata = False  # a ``teapluck`` metadata record was found (even a damaged one)
        self.records = 0  # message records met in the last pass, whatever their topic
        self.format_version = 0
        self.problems: list[str] = []
        self.count = 0
        self.lost = 0  # messages known to be lost (from the message indexes of bad chunks)
        self.complete = False
        self._channels: dict[int, Channel] = {}
        self._skipped: dict[str, list[Any]] = {}
        self._raw: frozenset[str] | set[str] = frozenset()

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
                yield from self._inner(split(unit[1], strict=True), topics)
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
            items = read_ahead(items, PREFETCH_UNITS)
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
            # the file's pages before ``dropped`` have left the page cache; a log mostly
            # cached already stays so (a second look at it reads it from memory)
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
                op, length = REC.unpack(head)
                sane = op in KNOWN_OPCODES and length <= MAX_RECORD
                if sane and pos + 9 + length > self.size and not self._has_tail:
                    # the file ends inside this record: recover a chunk's intact prefix
                    if op == OP_CHUNK:
                        recs = truncated_chunk(fh)
                        if recs:
                            yield ("recs", recs)
                    at = pos
                    yield call(lambda: self._problem(f"log is truncated (cut inside the record at byte {at}); "
                                                     f"{self.count} messages before the cut were read"))
                    break
                if not sane or pos + 9 + length > self.size:
                    new = resync(fh, pos + 1, self.size)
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
                if pos - dropped >= pagecache.DROP_BYTES:  # never, for a log left cached (dropped = size)
                    dropped = pagecache.drop_cached(fh, dropped, pos)
                if stop_after_metadata and op in (OP_CHUNK, OP_MESSAGE):
                    return  # the recorder writes its metadata before any data
                if op == OP_CHUNK:
                    try:
                        raw = self._chunk_data(body)
                    except Damage as e:
                        yield call(self._bad_chunk, at, body, str(e), read_indexes(fh, self.size))
                        pos = fh.tell()
                        continue
                    indexes = read_indexes(fh, self.size)
                    pos = fh.tell()
                    tiled = tiling(raw, indexes)
                    if tiled is not None:
                        yield ("chunk", raw, *tiled)
                        continue
                    try:
                        recs = split(raw, strict=True)
                    except Damage as e:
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

    def _known(self, cid: int) -> Channel | None:
        ch = self._channels.get(cid)
        if ch is None and not self._summary_tried:
            self._summary_tried = True
            for c in (summary_channels(self.path, self.size) if self._has_tail else []):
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
            elif wants_raw(ch, bulk):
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
            if op == OP_MESSAGE and len(body) >= MESSAGE_HEAD:
                ch = self._channels.get(U16.unpack_from(body, 0)[0])
                if ch is not None and wants_raw(ch, bulk):
                    b.bulk.setdefault(ch.topic, []).append(bytes(body[MESSAGE_HEAD:]))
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
                    cid, _seq, log_time, _pub = MSG.unpack_from(body, 0)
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
                    yield LogMessage(ch.topic, log_time, body[MESSAGE_HEAD:])
                    continue
                try:
                    data = decode(ch, body[MESSAGE_HEAD:], copy)
                except ValueError as e:
                    self.skip(ch.topic, log_time - self.time_offset_ns, str(e))  # the core's clock, as in the payloads
                    continue
                self.count += 1
                yield LogMessage(ch.topic, log_time, data)
            elif op == OP_CHANNEL:
                try:
                    ch = channel_record(body)
                except (struct.error, UnicodeDecodeError) as e:
                    self._problem(f"unreadable channel record skipped: {e}")
                    continue
                chans[ch.id] = ch

    def _metadata_record(self, body: bytes) -> None:
        try:
            name, off = string(body, 0)
            if name != METADATA_NAME:
                return
            self.has_metadata = True
            out = metadata_values(body, off)
        except (struct.error, UnicodeDecodeError) as e:
            self._problem(f"the teapluck metadata record is damaged ({e}); configuration unknown")
            return
        self.metadata = out
        for why in metadata_problems(out):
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
        lost = lost_by_channel(indexes)
        if lost:
            total = sum(lost.values())
            self.lost += total
            per = ", ".join(f"{self._channels[c].topic if c in self._channels else f'channel {c}'}: {n}"
                            for c, n in sorted(lost.items()))
            what = f"{total} messages lost ({per})"
        else:
            what = "its messages were lost (count unknown)"
        self._problem(f"damaged chunk at byte {at}{chunk_span(body)}: {why}; skipped, {what}")

    def _problem(self, text: str) -> None:
        self.problems.append(text)
