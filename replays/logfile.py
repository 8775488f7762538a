"""Streaming reader for teapluck MCAP logs.

Reads records in file order (which is the core's dispatch order for inputs
and outputs) with mcap's :class:`~mcap.stream_reader.StreamReader`, so a log
of any length is read in constant memory and a truncated log (a killed
process, a full disk) yields everything intact before the cut. What could not
be read is described in :attr:`LogReader.problems`, never silently dropped.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from teapluck.runtime.recorder import IMAGE_TOPIC, LOG_FORMAT_VERSION, METADATA_NAME


class LogError(Exception):
    """The file is not a readable teapluck log."""


@dataclass(frozen=True, slots=True)
class LogMessage:
    topic: str
    log_time: int
    data: Any  # dict for JSON channels; (format, bytes, t_ns) for images


class LogReader:
    """Iterate a log's messages in file order; metadata on the way.

    Usage::

        r = LogReader("run.mcap")
        for m in r.messages(): ...
        r.metadata, r.problems, r.count
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise LogError(f"{self.path}: no such file")
        if self.path.is_dir():
            raise LogError(f"{self.path}: is a directory, not a log")
        with open(self.path, "rb") as fh:
            magic = fh.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise LogError(f"{self.path}: not an MCAP file (bad magic bytes)")
        self.metadata: dict[str, Any] = {}
        self.problems: list[str] = []
        self.count = 0
        self.complete = False

    def read_metadata(self) -> dict[str, Any]:
        """Read just far enough to get the metadata record."""
        for _ in self.messages(stop_after_metadata=True):
            pass
        return self.metadata

    def messages(self, topics: set[str] | None = None,
                 stop_after_metadata: bool = False) -> Iterator[LogMessage]:
        from mcap.records import Channel, DataEnd, Footer, Message, Metadata
        from mcap.stream_reader import StreamReader

        channels: dict[int, Channel] = {}
        self.problems = []
        self.count = 0
        self.complete = False
        with open(self.path, "rb") as fh:
            reader = StreamReader(fh, validate_crcs=True, record_size_limit=1 << 30)
            it = reader.records
            try:
                for rec in it:
                    if isinstance(rec, Channel):
                        channels[rec.id] = rec
                    elif isinstance(rec, Metadata) and rec.name == METADATA_NAME:
                        self.metadata = _decode_metadata(rec.metadata, self.path)
                        if stop_after_metadata:
                            return
                    elif isinstance(rec, Message):
                        ch = channels.get(rec.channel_id)
                        if ch is None:
                            self.problems.append(f"message on unknown channel {rec.channel_id} skipped")
                            continue
                        if topics is not None and ch.topic not in topics:
                            continue
                        try:
                            data = _decode(ch, rec.data)
                        except ValueError as e:
                            self.problems.append(f"undecodable message on {ch.topic} at "
                                                 f"t={rec.log_time} skipped: {e}")
                            continue
                        self.count += 1
                        yield LogMessage(ch.topic, rec.log_time, data)
                    elif isinstance(rec, (DataEnd, Footer)):
                        self.complete = True
            except (GeneratorExit, LogError):
                raise
            except Exception as e:  # truncated or corrupt tail: keep what was read
                self.problems.append(_describe_cut(e, self.count))
        if not self.complete and not self.problems and not stop_after_metadata:
            self.problems.append(f"log is truncated (no end record) after {self.count} messages")


def _describe_cut(e: Exception, n: int) -> str:
    kind = type(e).__name__
    what = "log is truncated" if kind in ("EndOfFile", "EOFError") or "EndOfFile" in kind else \
        f"log is damaged ({kind}: {e})"
    return f"{what}; {n} messages before it were read"


def _decode_metadata(meta: dict[str, str], path: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in meta.items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    ver = int(out.get("log_format_version", 0) or 0)
    if ver > LOG_FORMAT_VERSION:
        raise LogError(f"{path}: written with log-format version {ver}, this teapluck reads up to "
                       f"{LOG_FORMAT_VERSION}; upgrade teapluck to read it")
    return out


def _decode(ch: Any, data: bytes) -> Any:
    if ch.message_encoding == "json":
        return json.loads(data)
    if ch.topic == IMAGE_TOPIC:
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        msg = CompressedImage()
        try:
            msg.ParseFromString(data)
        except Exception as e:
            raise ValueError(f"bad CompressedImage: {e}") from e
        return (msg.format, msg.data, msg.timestamp.ToNanoseconds())
    return data
