"""MCAP records as the log reader meets them: opcodes, the record walk
inside a chunk, chunk decompression and CRC, message indexes, and the
message types the reader hands out.

Plain functions over bytes with no reader state, so the walk
(:mod:`.reader`), the damage recovery (:mod:`.recovery`) and the tests share
one definition of the wire format (the MCAP specification, records section).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np

try:  # ISA-L's CRC-32: the same polynomial as zlib's, faster on the large camera chunks
    from isal.isal_zlib import crc32
except ImportError:  # pragma: no cover - a platform without isal wheels
    from zlib import crc32

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 7, 0x0C, 0x0F
KNOWN_OPCODES = set(range(1, 0x10))
MAX_RECORD = 1 << 31  # no teapluck record is near this; a longer length is damage

U16 = struct.Struct("<H")
U32 = struct.Struct("<I")
U64 = struct.Struct("<Q")
REC = struct.Struct("<BQ")
MSG = struct.Struct("<HIQQ")
CHUNK_HEAD = struct.Struct("<QQQI")
MESSAGE_HEAD = MSG.size  # channel id, sequence, log time, publish time: the body follows

_HEAD_COLS = np.arange(11)  # opcode (1), length (8), channel id (2) of a message record


class Damage(Exception):
    """A record's body could not be parsed."""


@dataclass(frozen=True, slots=True)
class LogMessage:
    topic: str
    log_time: int
    data: Any  # dict for JSON channels; (format, bytes, t_ns) for images


@dataclass(frozen=True, slots=True)
class Channel:
    id: int
    topic: str
    encoding: str


@dataclass(slots=True)
class Batch:
    """The messages of one chunk (or a few loose records), from
    :meth:`~teapluck.replays.logs.LogReader.batches`."""
    messages: list[LogMessage]  # decoded, in file order
    bulk: dict[str, list[Any]]  # topic -> undecoded message bodies (bytes-like), in file order


def string(b: Any, off: int) -> tuple[str, int]:
    """An MCAP string (u32 length, UTF-8) at ``off``; and the offset after it."""
    (n,) = U32.unpack_from(b, off)
    off += 4
    s = bytes(b[off:off + n])
    if len(s) != n:
        raise struct.error("string runs past the record")
    return s.decode(), off + n


def string_map(b: Any, off: int) -> dict[str, str]:
    """An MCAP ``Map<string, string>`` at ``off``."""
    (n,) = U32.unpack_from(b, off)
    off += 4
    end = off + n
    out: dict[str, str] = {}
    while off < end:
        k, off = string(b, off)
        v, off = string(b, off)
        out[k] = v
    return out


def channel_record(body: Any) -> Channel:
    """A channel record's id, topic and message encoding."""
    cid = U16.unpack_from(body, 0)[0]
    topic, off = string(body, 4)
    enc, _ = string(body, off)
    return Channel(cid, topic, enc)


def split(raw: bytes, strict: bool) -> list[tuple[int, Any]]:
    """The message and channel records inside a decompressed chunk, as
    ``(opcode, body view)``. ``strict``: a record running past the end is
    damage; otherwise (a truncated chunk) it is dropped."""
    out: list[tuple[int, Any]] = []
    mv = memoryview(raw)
    off, n = 0, len(raw)
    unpack = REC.unpack_from
    while off < n:
        if off + 9 > n:
            if strict:
                raise Damage("a record inside the chunk is cut short")
            break
        op, length = unpack(raw, off)
        end = off + 9 + length
        if end > n or op not in KNOWN_OPCODES:
            if strict:
                raise Damage(f"malformed record inside the chunk at {off}")
            break
        if op == OP_MESSAGE or op == OP_CHANNEL:
            out.append((op, mv[off + 9:end]))
        off = end
    return out


class ChunkDecoder:
    """A chunk record's body to its records' bytes: decompressed, length-
    and CRC-checked (:class:`Damage` otherwise). One zstd context per
    decoder: a walk runs on one thread at a time."""

    def __init__(self, validate_crcs: bool = True) -> None:
        self.validate_crcs = validate_crcs
        self._zstd: Any = None

    def __call__(self, body: bytes) -> bytes:
        try:
            _s, _e, usize, crc = CHUNK_HEAD.unpack_from(body, 0)
            comp, off = string(body, 28)
            (rlen,) = U64.unpack_from(body, off)
            off += 8
            data = memoryview(body)[off:off + rlen]
            if len(data) != rlen:
                raise Damage("chunk shorter than its records length")
            if comp == "zstd":
                if self._zstd is None:
                    import zstandard

                    self._zstd = zstandard.ZstdDecompressor()
                raw = self._zstd.decompress(data, max_output_size=usize)
            elif comp == "":
                raw = bytes(data)
            elif comp == "lz4":
                import lz4.frame

                raw = lz4.frame.decompress(data)
            else:
                raise Damage(f"unknown chunk compression {comp!r}")
        except Damage:
            raise
        except Exception as e:  # struct, zstd, lz4 errors: all mean a damaged chunk
            raise Damage(f"cannot decompress: {e}") from e
        if len(raw) != usize:
            raise Damage(f"decompressed to {len(raw)} bytes, expected {usize}")
        if self.validate_crcs and crc and crc32(raw) != crc:
            raise Damage("CRC mismatch")
        return raw


def read_indexes(fh: BinaryIO, size: int) -> list[bytes]:
    """The message index records right after a chunk (leaves ``fh`` after
    them; anything else is left for the walk)."""
    out: list[bytes] = []
    while True:
        here = fh.tell()
        head = fh.read(9)
        if len(head) < 9:
            fh.seek(here)
            break
        op, length = REC.unpack(head)
        if op != OP_MESSAGE_INDEX or here + 9 + length > size:
            fh.seek(here)
            break
        b = fh.read(length)
        if len(b) != length:
            fh.seek(here)
            break
        out.append(b)
    return out


def tiling(raw: bytes, indexes: list[bytes]) -> tuple[Any, Any, Any] | None:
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
            cid = U16.unpack_from(b, 0)[0]
            (n,) = U32.unpack_from(b, 2)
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
    head = buf[offs[:, None] + _HEAD_COLS]
    lengths = head[:, 1:9].copy().view("<u8")[:, 0].astype(np.int64)
    ends = offs + 9 + lengths
    if ((head[:, 0] != OP_MESSAGE).any() or offs[0] != 0 or ends[-1] != size or (ends[:-1] != offs[1:]).any()
            or (head[:, 9:11].copy().view("<u2")[:, 0] != cids).any() or (lengths < MESSAGE_HEAD).any()):
        return None
    return cids, offs, ends
