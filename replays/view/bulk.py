"""Force samples and motor status in bulk: a chunk's raw JSON bodies
decoded a batch at a time by Arrow's JSON reader with an explicit schema
(in C++, without the GIL, with ``json``'s values), falling back to ``json``
message by message, with the reader's field check, for a batch Arrow does
not read exactly."""
from __future__ import annotations

import json
import re
from typing import Any, Callable

import numpy as np

from teapluck.replays.logs import check_fields, loads, refuse_json_constant
from teapluck.replays.view.columns import BATCH, Columns
from teapluck.replays.view.tuning import arrow_pool
from teapluck.vocab.events import MOTORS
from teapluck.vocab.topics import INPUT_TOPICS

class Bulk:
    """Raw force or motor messages, decoded a batch at a time by Arrow's JSON
    reader (newline-delimited JSON, an explicit schema): in C++, without the
    GIL, and with ``json``'s values (correctly rounded doubles, 64-bit
    integers). A chunk's bodies are
    joined as they come (the reader hands out views into its chunk, which
    must not be kept alive for the 20 000 samples of a batch). A batch Arrow
    does not read exactly -- a field missing or of another type, not three
    motors, not JSON -- is decoded with ``json`` message by message instead,
    with the reader's field check (:func:`check_fields`): what is readable
    gives the same samples, the rest is skipped and reported."""

    def __init__(self, rec: Any, kind: str, skip: Callable[[str, int, str], None]) -> None:
        self.rec, self.kind = rec, kind
        self.skip = skip  # skip(topic, log_time, why): a message that could not be used, counted by the reader
        self.parts: list[bytes] = []
        self.n = 0
        self.cols = ([Columns(rec, "force/newtons", True)] if kind == "force"
                     else [Columns(rec, f"motors/{m}", True) for m in MOTORS])
        self.count = 0
        self.first_t: int | None = None
        self.last_t = 0

    def extend(self, bodies: list[Any]) -> None:
        self.parts.append(b"\n".join(bodies))
        self.n += len(bodies)
        if self.n >= BATCH:
            self.flush()

    def flush(self) -> None:
        if not self.n:
            return
        text = b"\n".join(self.parts)
        n = self.n
        got = _arrow_rows(text, self.kind, n)
        t, dev, vals = got if got is not None else self._json_columns(text, n)
        self.parts, self.n = [], 0
        if not len(t):
            return
        for c, v in zip(self.cols, vals):
            c.send(t, dev, v)
        self.count += len(t)
        if self.first_t is None:
            self.first_t = int(t[0])
        self.last_t = int(t[-1])

    def _json_columns(self, text: bytes, n: int) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """The batch decoded with ``json``, message by message: one that is
        not JSON or lacks a field is skipped and counted in :attr:`problems`."""
        try:
            rows: list[Any] = _json_rows(text)
        except (ValueError, UnicodeDecodeError, RecursionError):
            rows = []
        if len(rows) != n:  # something is not JSON: decode line by line (the recorder writes one per line)
            rows = []
            for line in text.split(b"\n"):
                try:
                    rows.append(loads(line))
                except ValueError as e:
                    rows.append(e)
        force = self.kind == "force"
        topic = INPUT_TOPICS[self.kind]
        t, dev, vals = [], [], []
        for r in rows:
            try:
                if isinstance(r, Exception):
                    raise r
                check_fields(topic, r)
                row = (int(r["t_ns"]), int(r["device_us"]),
                       (float(r["newtons"]),) if force else tuple(float(r["motors"][i]["position"]) for i in range(3)))
            except (ValueError, UnicodeDecodeError) as e:
                at = r.get("t_ns") if isinstance(r, dict) else None
                self.skip(topic, at if type(at) is int else None, str(e))
                continue
            t.append(row[0])
            dev.append(row[1])
            vals.append(row[2])
        cols = np.asarray(vals, np.float64).reshape(-1, 1 if force else 3)
        return np.asarray(t, np.int64), np.asarray(dev, np.int64), [cols[:, i] for i in range(cols.shape[1])]


def _arrow_rows(text: bytes, kind: str, n: int) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]] | None:
    """``(t_ns, device_us, [value columns])`` of ``n`` force or motor bodies
    (one per line) read by Arrow, or ``None`` if Arrow cannot read exactly
    that (the caller then uses ``json``)."""
    import pyarrow as pa
    import pyarrow.json as pj

    # every field of the message (docs/log-format.md), so that a value of another type or out of
    # the 64-bit range sends the batch to the validating json path
    value = ([("raw", pa.int64()), ("newtons", pa.float64())] if kind == "force" else
             [("motors", pa.list_(pa.struct([("position", pa.int64()), ("moving", pa.bool_()),
                                             ("stalled", pa.bool_()), ("limit", pa.bool_())])))])
    schema = pa.schema([("kind", pa.string()), ("seq", pa.int64()), ("t_ns", pa.int64()),
                        ("device_us", pa.int64()), *value])
    try:
        table = pj.read_json(pa.BufferReader(text),
                             read_options=pj.ReadOptions(use_threads=False, block_size=len(text) + 1),
                             parse_options=pj.ParseOptions(explicit_schema=schema,
                                                           unexpected_field_behavior="ignore"),
                             memory_pool=arrow_pool())
    except (pa.ArrowException, ValueError):
        return None
    if table.num_rows != n or any(c.null_count for c in table.columns):
        return None
    t = table.column("t_ns").to_numpy()
    dev = table.column("device_us").to_numpy()
    if not _all_equal(table.column("kind"), kind):
        return None
    if kind == "force":
        v = table.column("newtons").to_numpy()
        return (t, dev, [v]) if np.isfinite(v).all() else None
    motors = table.column("motors").combine_chunks()
    each = motors.flatten()
    pos = each.field("position")
    if (motors.value_lengths().to_numpy() != 3).any() or each.null_count or pos.null_count:
        return None
    p = pos.to_numpy().reshape(-1, 3).astype(np.float64)
    return t, dev, [p[:, i] for i in range(3)]


def _all_equal(col: Any, value: str) -> bool:
    import pyarrow.compute as pc

    return bool(pc.all(pc.equal(col, value)).as_py())


_SPACE = re.compile(r"\s*")


def _json_rows(text: bytes) -> list[Any]:
    """The JSON values in ``text``, one after the other (each may span lines)."""
    s = text.decode("utf-8")
    dec = json.JSONDecoder(parse_constant=refuse_json_constant)  # NaN, Infinity: not JSON
    rows, i = [], _SPACE.match(s, 0).end()
    while i < len(s):
        obj, i = dec.raw_decode(s, i)
        rows.append(obj)
        i = _SPACE.match(s, i).end()
    return rows
