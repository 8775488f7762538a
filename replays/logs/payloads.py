"""Message bodies and the metadata record as Python values: JSON checked
against the log's field schema (one definition, :mod:`teapluck.vocab.schemas`),
camera frames through :mod:`.protobuf`, and what is wrong with a metadata
record's shape."""
from __future__ import annotations

import json
from typing import Any

from teapluck.replays.logs.protobuf import decode_image
from teapluck.replays.logs.records import Channel, string_map
from teapluck.vocab.topics import IMAGE_TOPIC
from teapluck.vocab.schemas import CHANNEL_ENCODINGS, validate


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
    schema; other topics pass."""
    validate(topic, obj)


def wants_raw(ch: Channel, topics: frozenset[str] | set[str]) -> bool:
    """Whether messages of ``ch`` go out undecoded as one of ``topics``:
    only when the channel has the encoding its topic is decoded from."""
    return ch.topic in topics and ch.encoding == CHANNEL_ENCODINGS.get(ch.topic, ch.encoding)


def decode(ch: Channel, data: Any, copy: bool = True) -> Any:
    """A message body of channel ``ch`` as the reader hands it out: a dict
    for JSON, ``(format, bytes, t_ns)`` for a frame, else the bytes;
    ``ValueError`` saying what is wrong."""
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


def metadata_values(body: bytes, off: int) -> dict[str, Any]:
    """The values of a ``teapluck`` metadata record, its map starting at
    ``off`` (JSON where they parse, else the text). A damaged record raises
    ``struct.error`` or ``UnicodeDecodeError``."""
    out: dict[str, Any] = {}
    for k, v in string_map(body, off).items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def metadata_problems(meta: dict[str, Any]) -> list[str]:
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
