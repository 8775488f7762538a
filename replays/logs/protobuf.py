"""The camera's ``foxglove.CompressedImage`` messages read straight from
the protobuf wire format: the image bytes as a view into the log's chunk,
no copy and no message object per frame. Anything unexpected goes to the
protobuf library, which has the last word."""
from __future__ import annotations

from typing import Any


def varint(b: Any, i: int) -> tuple[int, int]:
    """A protobuf varint at ``i``; and the offset after it."""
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


def compressed_image(data: Any) -> tuple[str, memoryview, int] | None:
    """``(format, data view, t_ns)`` of a ``foxglove.CompressedImage``
    (timestamp = 1, data = 2, format = 3, frame_id = 4); ``None`` on
    anything this fast path does not read."""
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
                ln, i = varint(mv, i - 1)
            j = i + ln
            if j > n:
                return None
            if field == 1:
                sec = nanos = 0
                k = i
                while k < j:
                    tkey, k = varint(mv, k)
                    if tkey & 7 != 0:
                        return None
                    v, k = varint(mv, k)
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


def decode_image(data: Any, copy: bool = True) -> tuple[str, Any, int]:
    """A ``/camera/image`` message body (``foxglove.CompressedImage``) as
    ``(format, encoded bytes, t_ns)`` -- with ``copy=False`` the bytes are a
    view into ``data`` when they can be; ``ValueError`` if it is not one."""
    fast = compressed_image(data)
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
