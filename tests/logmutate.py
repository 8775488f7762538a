"""Hostile logs for the tests: copies of a log with chosen messages,
channels or metadata changed (the payload edits of :func:`mutate`), and the
byte-level damage of the fuzz test (cuts, bit flips)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

Edit = Callable[[str, bytes], "bytes | None"]


def mutate(src: Path, dst: Path, edit: Edit | None = None, *, encodings: dict[str, str] | None = None,
           metadata: Callable[[dict[str, str]], dict[str, str]] | None = None,
           chunk_size: int = 1 << 20) -> Path:
    """Copy ``src`` to ``dst`` passing every message body through
    ``edit(topic, body)`` (return new bytes, ``(topic, bytes)`` to move it to
    another channel seen before it, or None to drop it); channels
    named in ``encodings`` get that ``message_encoding``; ``metadata`` edits
    the ``teapluck`` metadata record (its values are strings)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        w = Writer(fo, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile="", library=r.get_header().library)
        for md in r.iter_metadata():
            meta = dict(md.metadata)
            if metadata is not None and md.name == "teapluck":
                meta = metadata(meta)
            w.add_metadata(md.name, meta)
        schemas: dict[int, int] = {}
        chans: dict[int, int] = {}
        by_topic: dict[str, int] = {}
        for schema, ch, msg in r.iter_messages(log_time_order=False):
            if ch.id not in chans:
                sid = 0
                if schema is not None:
                    if schema.id not in schemas:
                        schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                    sid = schemas[schema.id]
                enc = (encodings or {}).get(ch.topic, ch.message_encoding)
                chans[ch.id] = w.register_channel(ch.topic, enc, sid)
            by_topic[ch.topic] = chans[ch.id]
            data = msg.data if edit is None else edit(ch.topic, msg.data)
            if data is None:
                continue
            cid = chans[ch.id]
            if isinstance(data, tuple):
                cid, data = by_topic[data[0]], data[1]
            w.add_message(cid, msg.log_time, data, msg.publish_time, msg.sequence)
        w.finish()
    return dst


def on_first(topic: str, change: Callable[[dict], Any], where: Callable[[dict], bool] = lambda d: True) -> Edit:
    """An edit changing the first JSON message on ``topic`` (for which
    ``where`` holds) with ``change(obj)`` (which returns the new value, or
    edits ``obj`` in place and returns None); the result is written as JSON
    text, or as is if it is bytes."""
    done = [False]

    def edit(t: str, body: bytes) -> bytes:
        if done[0] or t != topic:
            return body
        obj = json.loads(body)
        if not where(obj):
            return body
        done[0] = True
        new = change(obj)
        new = obj if new is None else new
        return new if isinstance(new, bytes) else json.dumps(new, separators=(",", ":")).encode()
    return edit


def cut(data: bytes, at: int) -> bytes:
    return data[:at]


def flip(data: bytes, rng: Any, n: int = 1) -> bytes:
    b = bytearray(data)
    for _ in range(n):
        i = int(rng.integers(len(b)))
        b[i] ^= 1 << int(rng.integers(8))
    return bytes(b)


_ODD = [None, True, 0, -1, 1 << 63, 10 ** 400, 0.5, -1e30, "", "far", [], [1], {}, {"x": 1}]


def mutate_value(obj: Any, rng: Any) -> Any:
    """``obj`` (a decoded JSON message) with one value somewhere replaced by
    an odd one, or one key dropped."""
    spots: list[tuple[Any, Any]] = []

    def walk(o: Any) -> None:
        if isinstance(o, dict):
            for k, v in o.items():
                spots.append((o, k))
                walk(v)
        elif isinstance(o, list):
            for i, v in enumerate(o):
                spots.append((o, i))
                walk(v)
    new = json.loads(json.dumps(obj))
    walk(new)
    if not spots:
        return _ODD[int(rng.integers(len(_ODD)))]
    parent, key = spots[int(rng.integers(len(spots)))]
    if isinstance(parent, dict) and rng.random() < 0.3:
        del parent[key]
    else:
        parent[key] = _ODD[int(rng.integers(len(_ODD)))]
    return new


def fuzz_variants(src: Path, folder: Path, rng: Any, cuts: int, flips: int, payloads: int,
                  rate: float = 0.02) -> list[Path]:
    """Damaged copies of the log ``src``: cut at ``cuts`` offsets, ``flips``
    copies with 1-8 flipped bits, and ``payloads`` copies where a ``rate``
    share of the JSON messages carry a mutated value (:func:`mutate_value`)
    and some frames are truncated."""
    data = src.read_bytes()
    out: list[Path] = []
    for i, at in enumerate(sorted(int(x) for x in rng.integers(0, len(data), cuts))):
        p = folder / f"cut{i}_{at}.mcap"
        p.write_bytes(cut(data, at))
        out.append(p)
    for i in range(flips):
        p = folder / f"flip{i}.mcap"
        p.write_bytes(flip(data, rng, int(rng.integers(1, 9))))
        out.append(p)
    for i in range(payloads):
        seed = int(rng.integers(1 << 31))

        def edit(topic: str, body: bytes, r: Any = __import__("numpy").random.default_rng(seed)) -> bytes:
            if r.random() >= rate:
                return body
            if topic == "/camera/image":
                return body[:int(r.integers(len(body) + 1))]
            try:
                return json.dumps(mutate_value(json.loads(body), r)).encode()
            except ValueError:
                return body
        out.append(mutate(src, folder / f"payload{i}.mcap", edit))
    return out
