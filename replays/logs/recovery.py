"""Reading on past damage: the intact prefix of a chunk cut by a
truncation, the next plausible chunk after a damaged record length, how many
messages a bad chunk held, and the channel definitions from the summary
section when the chunk that held them is lost.

The reader (:mod:`.reader`) decides what to report; these functions only
find what can still be read.
"""
from __future__ import annotations

import struct
from collections import Counter
from pathlib import Path
from typing import Any, BinaryIO

from teapluck.replays.logs.records import (
    CHUNK_HEAD, MAX_RECORD, OP_CHANNEL, OP_FOOTER, REC, U16, U32, U64, Channel, channel_record, split, string,
)

RESYNC_BLOCK = 1 << 22  # bytes scanned per read while looking for the next chunk header


def plausible_chunk(head: bytes, length: int) -> bool:
    """Does ``head`` (the first bytes of a record body) read as a chunk header
    consistent with the record ``length``?"""
    try:
        t0, t1, usize, _crc = CHUNK_HEAD.unpack_from(head, 0)
        (clen,) = U32.unpack_from(head, 28)
        if clen > 8:
            return False
        comp = head[32:32 + clen].decode()
        (rlen,) = U64.unpack_from(head, 32 + clen)
    except (struct.error, UnicodeDecodeError):
        return False
    if comp not in ("", "zstd", "lz4") or t0 > t1 or usize > MAX_RECORD:
        return False
    expect = 8 + 8 + 8 + 4 + 4 + clen + 8 + rlen
    return expect == length


def resync(fh: BinaryIO, start: int, size: int) -> int | None:
    """The offset of the next plausible chunk record at or after ``start``
    in a file of ``size`` bytes; ``None`` if there is none."""
    pos = start
    while pos < size:
        fh.seek(pos)
        buf = fh.read(RESYNC_BLOCK + 64)
        i = buf.find(b"\x06")
        while 0 <= i < RESYNC_BLOCK:
            if i + 9 <= len(buf):
                length = U64.unpack_from(buf, i + 1)[0]
                if pos + i + 9 + length <= size and length <= MAX_RECORD:
                    fh.seek(pos + i + 9)
                    if plausible_chunk(fh.read(64), length):
                        return pos + i
            i = buf.find(b"\x06", i + 1)
        pos += RESYNC_BLOCK
    return None


def truncated_chunk(fh: BinaryIO) -> list[tuple[int, Any]]:
    """The whole records at the start of a chunk that the file's end cut
    (``fh`` is at the chunk's body): a zstd stream decompresses up to the
    cut."""
    body = fh.read()
    try:
        comp, off = string(body, 28)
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
    return split(raw, strict=False)


def lost_by_channel(indexes: list[bytes]) -> Counter[int]:
    """Messages per channel id that a chunk held, from the message index
    records that followed it."""
    lost: Counter[int] = Counter()
    for b in indexes:
        try:
            cid = U16.unpack_from(b, 0)[0]
            (n,) = U32.unpack_from(b, 2)
            lost[cid] += n // 16
        except struct.error:
            pass
    return lost


def chunk_span(body: bytes) -> str:
    """`` (t=a..b s)``: the log times a chunk's header says it covers; ``""``
    if the header is unreadable."""
    try:
        t0, t1 = CHUNK_HEAD.unpack_from(body, 0)[:2]
    except struct.error:
        return ""
    return f" (t={t0 / 1e9:.3f}..{t1 / 1e9:.3f} s)"


def summary_channels(path: Path, size: int) -> list[Channel]:
    """Channel definitions from the summary section of a complete file (one
    that ends in the magic bytes); ``[]`` where there is none to read."""
    out: list[Channel] = []
    try:
        with open(path, "rb") as fh:
            fh.seek(size - 8 - 29)
            op, _len = REC.unpack(fh.read(9))
            (start,) = U64.unpack(fh.read(8))
            if op != OP_FOOTER or not 8 < start < size:
                return []
            fh.seek(start)
            raw = fh.read(size - 8 - 29 - start)
        for op, body in split(raw, strict=False):
            if op == OP_CHANNEL:
                out.append(channel_record(body))
    except (OSError, struct.error, UnicodeDecodeError):
        return []
    return out
