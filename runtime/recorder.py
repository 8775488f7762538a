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
import queue
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from teapluck.runtime.events import Event

LOG_FORMAT_VERSION = 1
"""Bumped whenever a channel or field changes meaning (``docs/log-format.md``)."""

INPUT_TOPICS = {
    "force": "/finger/force",
    "motors": "/finger/motors",
    "detections": "/vision/detections",
}
DEFAULT_INPUT_TOPIC = "/core/input"
OUTPUT_TOPICS = {
    "transition": "/machine/transition",
    "command": "/finger/command",
    "detector": "/core/detector",
    "positioner": "/positioner/command",
    "attempt": "/machine/attempt",
    "error": "/core/error",
}
IMAGE_TOPIC = "/camera/image"
SUMMARY_TOPIC = "/run/summary"
METADATA_NAME = "teapluck"


def input_topic(kind: str) -> str:
    return INPUT_TOPICS.get(kind, DEFAULT_INPUT_TOPIC)


class RecorderError(Exception):
    """The log could not be opened or written."""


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


def _json_schema(title: str, props: dict[str, Any]) -> bytes:
    return json.dumps({"$schema": "https://json-schema.org/draft/2020-12/schema",
                       "title": title, "type": "object", "properties": props}).encode()


_INT = {"type": "integer"}
_NUM = {"type": "number"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}
_COMMON = {"seq": _INT, "t_ns": _INT}
_MOTOR = {"type": "object", "properties": {"position": _INT, "moving": _BOOL,
                                           "stalled": _BOOL, "limit": _BOOL}}
_TARGET = {"type": "object", "properties": {
    "box": {"type": "array", "items": _INT}, "area": _INT,
    "centroid": {"type": "array", "items": _NUM},
    "picking_point": {"type": "array", "items": _NUM}, "confidence": _NUM}}

SCHEMAS: dict[str, bytes] = {
    "/finger/force": _json_schema("teapluck.ForceSample", {
        **_COMMON, "kind": _STR, "device_us": _INT, "raw": _INT,
        "newtons": {"anyOf": [_NUM, {"enum": ["nan", "inf", "-inf"]}]}}),
    "/finger/motors": _json_schema("teapluck.MotorStatus", {
        **_COMMON, "kind": _STR, "device_us": _INT,
        "motors": {"type": "array", "items": _MOTOR},
        "a_switch": _MOTOR, "a_pull": _MOTOR, "b_switch": _MOTOR}),
    "/vision/detections": _json_schema("teapluck.Detections", {
        **_COMMON, "kind": _STR, "frame_index": _INT, "frame_t_ns": _INT,
        "targets": {"type": "array", "items": _TARGET}}),
    "/core/input": _json_schema("teapluck.InputEvent", {
        **_COMMON, "kind": _STR, "name": _STR, "reason": _STR, "code": _STR,
        "message": _STR, "x_mm": _NUM, "y_mm": _NUM, "device_us": _INT, "raw": _INT, "newtons": _NUM}),
    "/machine/transition": _json_schema("teapluck.Transition", {
        **_COMMON, "trigger": _STR, "source": _STR, "dest": _STR, "why": _STR}),
    "/finger/command": _json_schema("teapluck.Command", {
        **_COMMON, "name": _STR, "motor": _STR, "motors": {"type": "array", "items": _STR},
        "position": _INT, "speed": _NUM, "steps": _INT, "force_n": _NUM, "limit_n": _NUM}),
    "/core/detector": _json_schema("teapluck.DetectorFired", {
        **_COMMON, "detector": _STR, "trigger": _STR, "value": _NUM}),
    "/positioner/command": _json_schema("teapluck.PositionerMove", {
        **_COMMON, "x_mm": _NUM, "y_mm": _NUM}),
    "/machine/attempt": _json_schema("teapluck.Attempt", {
        **_COMMON, "attempt": _INT, "outcome": _STR, "target": _TARGET,
        "peak_force_n": _NUM, "clamp_force_n": _NUM, "pull_mm": _NUM, "detail": _STR}),
    "/core/error": _json_schema("teapluck.Error", {**_COMMON, "where": _STR, "error": _STR}),
    "/run/summary": _json_schema("teapluck.RunSummary", {
        "attempts": _INT, "counts": {"type": "object"}, "success_rate": _NUM,
        "exit_reason": _STR}),
}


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
                 split_ns: int | None = None) -> None:
        self.path = Path(path)
        self.paths: list[Path] = []
        self._metadata = metadata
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
        try:
            self._fh = open(p, "wb")
        except OSError as e:
            raise RecorderError(f"cannot write log {p}: {e.strerror}") from e
        self.paths.append(p)
        self._w = Writer(self._fh, chunk_size=self._chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library=f"teapluck log-format {LOG_FORMAT_VERSION}")
        self._channels: dict[str, int] = {}
        for topic, schema in SCHEMAS.items():
            sid = self._w.register_schema(name=json.loads(schema)["title"],
                                          encoding="jsonschema", data=schema)
            self._channels[topic] = self._w.register_channel(topic, "json", sid)
        name, data = _image_schema()
        sid = self._w.register_schema(name=name, encoding="protobuf", data=data)
        self._channels[IMAGE_TOPIC] = self._w.register_channel(IMAGE_TOPIC, "protobuf", sid)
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
                self._w.finish()
            finally:
                self._fh.close()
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

    def _write(self, topic: str, t_ns: int, item: tuple) -> None:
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
            data = _encode_image(index, ts, payload, fmt)
        if self._split_bytes is not None or self._split_ns is not None:
            self._maybe_split(t_ns)
        n = self._seq.get(topic, 0)
        self._seq[topic] = n + 1
        with self._lock:
            self._w.add_message(self._channels[topic], log_time=t_ns, data=data,
                                publish_time=t_ns, sequence=n)
            self.messages += 1
        self._maybe_flush()

    def _maybe_flush(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_flush >= self._flush_interval:
            with self._lock:
                if not self._closed or self._thread is not None:
                    self._w.flush()
            self._last_flush = now


def _encode_image(index: int, t_ns: int, payload: bytes, fmt: str) -> bytes:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    msg = CompressedImage(frame_id="camera", data=payload, format=fmt)
    msg.timestamp.FromNanoseconds(t_ns)
    return msg.SerializeToString()
