"""Recorders: every boundary of the core, as it happens.

:class:`McapRecorder` writes the run's MCAP log (the contract is
``docs/log-format.md``): inputs on the channel of their kind, outputs
(transitions, commands, detector firings, positioner moves, attempt outcomes,
errors) on theirs, camera frames as ``foxglove.CompressedImage``. Writing
happens on a writer thread so the core never waits on compression or the
disk, and the writer flushes at least once a second so a killed process loses
at most the last second. :class:`MemoryRecorder` keeps outputs in memory for
replay checks and tests.
"""
from __future__ import annotations

import json
import os
import queue
import stat
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Callable

from teapluck.runtime.foxglove import ViewerChannels
from teapluck.vocab.errors import LogError
from teapluck.vocab.events import Event
from teapluck.vocab.schemas import CHANNEL_TITLES, channel_schema_bytes
from teapluck.vocab.topics import IMAGE_TOPIC, METADATA_NAME, OUTPUT_TOPICS, SUMMARY_TOPIC, input_topic

LOG_FORMAT_VERSION = 1
"""Bumped whenever a channel or field changes meaning (``docs/log-format.md``)."""


class RecorderError(LogError):
    """The log could not be opened or written."""


class LogWriteError(RecorderError):
    """Writing the log failed during the run (a full disk, a device error):
    what was written before stays readable."""


def write_failure(e: OSError) -> str:
    """``log write failed: no space left on device`` and the like."""
    why = os.strerror(e.errno).lower() if e.errno else (e.strerror or str(e))
    return f"log write failed: {why}"


def open_log_file(p: Path, overwrite: bool) -> BinaryIO:
    """Open ``p`` for a new log, exclusively: an existing log is refused
    unless ``overwrite`` (then it is unlinked, so a run still writing it
    keeps its own file and the two never interleave); the file is created
    with ``O_EXCL``, so two runs started on one path at once cannot both
    have it. Character devices (``/dev/null``) are written as they are."""
    try:
        st = os.stat(p)
    except FileNotFoundError:
        st = None
    except OSError as e:
        raise RecorderError(f"cannot write log {p}: {e.strerror}") from None
    try:
        if st is not None and stat.S_ISCHR(st.st_mode):
            return open(p, "wb")
        if st is not None and not stat.S_ISREG(st.st_mode):
            raise RecorderError(f"cannot write log {p}: not a regular file")
        if st is not None:
            if not overwrite:
                raise RecorderError(f"log {p} exists (another run's log?): choose another path, "
                                    f"or --overwrite to replace it")
            os.unlink(p)
        return open(p, "xb")
    except FileExistsError:
        raise RecorderError(f"log {p} was just created by another run: choose another path") from None
    except OSError as e:
        raise RecorderError(f"cannot write log {p}: {e.strerror}") from None


class Recorder(ABC):
    """Receives every boundary of a run, in the order it happens."""

    @abstractmethod
    def input(self, seq: int, ev: Event) -> None:
        """An input event, numbered by dispatch order."""

    @abstractmethod
    def output(self, kind: str, data: dict[str, Any]) -> None:
        """An output of the core: ``kind`` is a key of :data:`OUTPUT_TOPICS`."""

    def frame(self, index: int, t_ns: int, data: bytes, fmt: str) -> None:
        """An encoded camera frame (``fmt``: ``jpeg`` or ``png``)."""

    def summary(self, data: dict[str, Any]) -> None:
        """The run's end-of-run summary."""

    def close(self) -> None:
        """Finish the log. Idempotent."""

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class NullRecorder(Recorder):
    def input(self, seq: int, ev: Event) -> None:
        pass

    def output(self, kind: str, data: dict[str, Any]) -> None:
        pass


@dataclass
class MemoryRecorder(Recorder):
    """Keeps outputs (and optionally inputs) as plain dicts."""

    keep_inputs: bool = False
    outputs: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    inputs: list[tuple[int, Event]] = field(default_factory=list)
    summaries: list[dict[str, Any]] = field(default_factory=list)

    def input(self, seq: int, ev: Event) -> None:
        if self.keep_inputs:
            self.inputs.append((seq, ev))

    def output(self, kind: str, data: dict[str, Any]) -> None:
        self.outputs.append((kind, data))

    def summary(self, data: dict[str, Any]) -> None:
        self.summaries.append(data)


def _image_schema() -> tuple[str, bytes]:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from mcap_protobuf.schema import build_file_descriptor_set

    return (CompressedImage.DESCRIPTOR.full_name,
            build_file_descriptor_set(CompressedImage).SerializeToString())


def _encode_json(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


class McapRecorder(Recorder):
    """One MCAP file per run, zstd chunks, flushed at least every second.

    ``metadata`` goes into a ``teapluck`` metadata record (values JSON-encoded
    where they are not strings). With ``split_bytes`` or ``split_ns`` the log
    continues in ``run.part001.mcap``, ... once a part reaches that size or
    duration; every part is a complete MCAP file with its own metadata
    (``part``, ``first_part``), and the parts in order are the run. With ``threaded`` (live runs) encoding and
    writing happen on a writer thread; without it (simulation as fast as the
    CPU allows) on the caller's.
    """

    _STOP = object()

    def __init__(self, path: str | Path, metadata: dict[str, Any], *,
                 threaded: bool = True, flush_interval_s: float = 0.5,
                 chunk_size: int = 1 << 20, split_bytes: int | None = None,
                 split_ns: int | None = None, overwrite: bool = True,
                 on_error: Callable[[str], None] | None = None) -> None:
        self.path = Path(path)
        self._overwrite = overwrite
        self.on_error = on_error  # called once, from the writing thread, when a write fails
        self.failed: str | None = None  # why writing stopped (``log write failed: ...``)
        self.dropped = 0  # messages not written after a write failed
        self.paths: list[Path] = []
        self._metadata, self._offset = with_time_offset(metadata)
        self._viewer = ViewerChannels(self._metadata, self._offset)
        self._chunk_size = chunk_size
        self._split_bytes, self._split_ns = split_bytes, split_ns
        self._part = -1
        self._part_t0: int | None = None
        self._open_part()
        self._seq: dict[str, int] = {}
        self._flush_interval = flush_interval_s
        self._last_flush = time.monotonic()
        self._closed = False
        self._error: BaseException | None = None
        self.messages = 0
        self._lock = threading.Lock()
        self._q: queue.Queue[Any] | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._q = queue.Queue(maxsize=200_000)
            self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
            self._thread.start()

    @staticmethod
    def part_path(path: Path, part: int) -> Path:
        """``run.mcap``, then ``run.part001.mcap``, ``run.part002.mcap``, ..."""
        return path if part == 0 else path.with_name(f"{path.stem}.part{part:03d}{path.suffix}")

    def _open_part(self) -> None:
        """Start the next file of the log: schemas, channels, metadata again,
        so every part stands alone."""
        from mcap.writer import CompressionType, Writer

        self._part += 1
        p = self.part_path(self.path, self._part)
        self._fh = open_log_file(p, self._overwrite)
        self.paths.append(p)
        self._w = Writer(self._fh, chunk_size=self._chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library=f"teapluck log-format {LOG_FORMAT_VERSION}")
        self._channels: dict[str, int] = {}
        for topic, title in CHANNEL_TITLES.items():
            sid = self._w.register_schema(name=title, encoding="jsonschema", data=channel_schema_bytes(topic))
            self._channels[topic] = self._w.register_channel(topic, "json", sid)
        name, data = _image_schema()
        sid = self._w.register_schema(name=name, encoding="protobuf", data=data)
        self._channels[IMAGE_TOPIC] = self._w.register_channel(IMAGE_TOPIC, "protobuf", sid)
        self._channels.update(self._viewer.register(self._w))
        meta = {k: v if isinstance(v, str) else json.dumps(v, sort_keys=True)
                for k, v in self._metadata.items()}
        meta["log_format_version"] = str(LOG_FORMAT_VERSION)
        if self._split_bytes or self._split_ns:
            meta["part"] = str(self._part)
            meta["first_part"] = self.path.name
        self._w.add_metadata(METADATA_NAME, meta)
        self._part_t0 = None

    def _maybe_split(self, t_ns: int) -> None:
        if self._part_t0 is None:
            self._part_t0 = t_ns
        big = self._split_bytes is not None and self._fh.tell() >= self._split_bytes
        long = self._split_ns is not None and t_ns - self._part_t0 >= self._split_ns
        if big or long:
            with self._lock:
                self._w.finish()
                self._fh.close()
                self._open_part()

    # -- Recorder ----------------------------------------------------------
    def input(self, seq: int, ev: Event) -> None:
        self._submit(input_topic(ev.kind), ev.t_ns, ("input", seq, ev))

    def output(self, kind: str, data: dict[str, Any]) -> None:
        self._submit(OUTPUT_TOPICS[kind], data["t_ns"], ("raw", data))

    def frame(self, index: int, t_ns: int, data: bytes, fmt: str) -> None:
        self._submit(IMAGE_TOPIC, t_ns, ("image", index, t_ns, data, fmt))

    def summary(self, data: dict[str, Any]) -> None:
        self._submit(SUMMARY_TOPIC, data.get("t_ns", 0), ("raw", data))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._thread is not None and self._q is not None:
            self._q.put(self._STOP)
            self._thread.join()
        with self._lock:
            try:
                if self.failed is None:
                    self._w.finish()
            except OSError as e:
                self._fail(write_failure(e))
            finally:
                try:
                    self._fh.close()
                except OSError as e:  # the buffered tail could not be written either
                    self._fail(write_failure(e))
        if self.failed is not None:
            raise LogWriteError(f"{self.failed} ({self.path}: the log holds what was written before; "
                                f"{self.dropped} messages not written)")
        if self._error is not None:
            raise RecorderError(f"writing {self.path} failed: {self._error}") from self._error

    # -- internals -----------------------------------------------------------
    def _submit(self, topic: str, t_ns: int, item: tuple) -> None:
        if self._closed:
            raise RecorderError(f"log {self.path} is already closed")
        if self._q is not None:
            self._q.put((topic, t_ns, item))
        else:
            self._write(topic, t_ns, item)

    def _drain(self) -> None:
        assert self._q is not None
        while True:
            try:
                got = self._q.get(timeout=self._flush_interval)
            except queue.Empty:
                self._maybe_flush(force=True)
                continue
            if got is self._STOP:
                return
            try:
                self._write(*got)
            except Exception as e:  # keep draining; report at close
                self._error = self._error or e


    def _fail(self, why: str) -> None:
        """The first write failure: stop writing, tell the run (``on_error``)."""
        if self.failed is not None:
            return
        self.failed = why
        if self.on_error is not None:
            self.on_error(why)

    def _write(self, topic: str, t_ns: int, item: tuple) -> None:
        if self.failed is not None:
            self.dropped += 1
            return
        try:
            self._write_one(topic, t_ns, item)
        except OSError as e:
            self.dropped += 1
            self._fail(write_failure(e))
        except RecorderError as e:  # the next part of a split log could not be opened
            self.dropped += 1
            self._fail(f"log write failed: {e}")

    def _write_one(self, topic: str, t_ns: int, item: tuple) -> None:
        tag = item[0]
        if tag == "input":
            _, seq, ev = item
            d = ev.to_dict()
            d["seq"] = seq
            data = _encode_json(d)
        elif tag == "raw":
            data = _encode_json(item[1])
        else:
            _, index, ts, payload, fmt = item
            data = _encode_image(index, self._offset + ts, payload, fmt)
        if self._split_bytes is not None or self._split_ns is not None:
            self._maybe_split(t_ns)
        self._add(topic, t_ns, data)
        for v_topic, v_t_ns, v_data in self._viewer.derived(topic, item):
            self._add(v_topic, v_t_ns, v_data)
        self._maybe_flush()

    def _add(self, topic: str, t_ns: int, data: bytes) -> None:
        n = self._seq.get(topic, 0)
        self._seq[topic] = n + 1
        t = self._offset + t_ns
        with self._lock:
            self._w.add_message(self._channels[topic], log_time=t, data=data, publish_time=t, sequence=n)
            self.messages += 1

    def _maybe_flush(self, force: bool = False) -> None:
        now = time.monotonic()
        if self.failed is None and (force or now - self._last_flush >= self._flush_interval):
            try:
                with self._lock:
                    if not self._closed or self._thread is not None:
                        self._w.flush()
            except OSError as e:
                self._fail(write_failure(e))
            self._last_flush = now


def with_time_offset(metadata: dict[str, Any]) -> tuple[dict[str, Any], int]:
    """The metadata with the run's wall-clock start: a live run's
    ``epoch_ns`` (its clock's), else now. Log times and protobuf timestamps
    are that start plus the core's clock, and ``time_offset_ns`` says so
    (readers subtract it; absent in older logs: 0)."""
    meta = dict(metadata)
    epoch = meta.get("epoch_ns")
    if not isinstance(epoch, int) or isinstance(epoch, bool) or epoch <= 0:
        epoch = time.time_ns()
        meta["epoch_ns"] = epoch
    meta["time_offset_ns"] = epoch
    return meta, epoch


def _encode_image(index: int, t_ns: int, payload: bytes, fmt: str) -> bytes:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    msg = CompressedImage(frame_id="camera", data=payload, format=fmt)
    msg.timestamp.FromNanoseconds(t_ns)
    return msg.SerializeToString()
