"""Rows batched into ``send_columns`` calls: one scalar series, text log
rows, and the detections' boxes and picking points (read with a few regex
passes over a chunk's joined bodies, ``json`` for those that do not fit)."""
from __future__ import annotations

import re
from typing import Any, Callable

import numpy as np

from teapluck.replays.logs import check_fields, loads
from teapluck.vocab.topics import INPUT_TOPICS

BATCH = 20_000  # samples per send_columns call: bounded memory for any log length
DETECTIONS_TOPIC = INPUT_TOPICS["detections"]


def time_col(t: list[int] | np.ndarray) -> Any:
    """The ``run_time`` index column of times ``t`` (ns)."""
    import rerun as rr

    return rr.TimeColumn("run_time", duration=np.asarray(t, np.int64).astype("timedelta64[ns]"))


class Columns:
    """Buffers one scalar series and flushes it with ``send_columns``."""

    def __init__(self, rec: Any, entity: str, device: bool) -> None:
        self.rec, self.entity, self.device = rec, entity, device
        self.t: list[int] = []
        self.dev: list[int] = []
        self.v: list[float] = []

    def add(self, t_ns: int, device_us: int, v: float) -> None:
        self.t.append(t_ns)
        self.dev.append(device_us)
        self.v.append(v)
        if len(self.t) >= BATCH:
            self.flush()

    def flush(self) -> None:
        if self.t:
            self.send(np.asarray(self.t, np.int64), np.asarray(self.dev, np.int64), np.asarray(self.v, np.float64))
        self.t, self.dev, self.v = [], [], []

    def send(self, t: np.ndarray, dev: np.ndarray, v: np.ndarray) -> None:
        import rerun as rr

        idx = [time_col(t)]
        if self.device:
            idx.append(rr.TimeColumn("device_time", duration=(dev * 1000).astype("timedelta64[ns]")))
        rr.send_columns(self.entity, indexes=idx, columns=rr.Scalars.columns(scalars=v), recording=self.rec)


class TextRows:
    """``TextLog`` rows of one entity, batched into ``send_columns`` calls."""

    def __init__(self, rec: Any, entity: str) -> None:
        self.rec, self.entity = rec, entity
        self.t: list[int] = []
        self.text: list[str] = []
        self.level: list[str] = []

    def add(self, t_ns: int, text: str, level: str) -> None:
        self.t.append(int(t_ns))
        self.text.append(text)
        self.level.append(level)
        if len(self.t) >= 4096:
            self.flush()

    def flush(self) -> None:
        import rerun as rr

        if not self.t:
            return
        rr.send_columns(self.entity, indexes=[time_col(self.t)],
                        columns=rr.TextLog.columns(text=self.text, level=self.level), recording=self.rec)
        self.t, self.text, self.level = [], [], []


_DET_KEYS = (b'"frame_t_ns":', b'"seq":', b'"box":', b'"picking_point":')
_DET_T_RE = re.compile(rb'"frame_t_ns":(-?\d+)[,}]')
_DET_SEQ_RE = re.compile(rb'"seq":(-?\d+)[,}]')
_BOX_RE = re.compile(rb'"box":\[([^\]]*)\]')
_PICK_RE = re.compile(rb'"picking_point":\[([^\]]*)\]')


class Detections:
    """Target boxes and picking points per frame, batched (one row per
    detections input, empty rows clear the previous frame's).

    A chunk's detections are read with a few regex passes over their joined
    bodies rather than a ``json.loads`` of each, checked body by body: each has
    one ``frame_t_ns`` and ``seq``, and as many picking points as boxes,
    each box four numbers and each point two. Chunks that do not fit are
    decoded with ``json``: same result."""

    def __init__(self, rec: Any) -> None:
        self.rec = rec
        self.t: list[int] = []
        self.lengths: list[int] = []
        self.boxes: list[np.ndarray] = []  # (n, 4) per chunk
        self.picks: list[np.ndarray] = []  # (n, 2) per chunk

    def extend(self, bodies: list[Any], skip: Callable[[str, int | None, str], None]) -> list[tuple[Any, ...]]:
        """Add a chunk's detections; ``(seq, frame_t_ns, boxes, picking
        points)`` of those with targets are returned (for the lazy masks and
        the chosen target)."""
        text = b"\n".join(bodies)
        got = self._fast(text, bodies)
        if got is None:
            got = self._slow(bodies, skip)
        ts, seqs, lengths, boxes, picks = got
        self.t += ts
        self.lengths += lengths
        self.boxes.append(boxes)
        self.picks.append(picks)
        if len(self.t) >= 1024:
            self.flush()
        out, at = [], 0
        for q, t, n in zip(seqs, ts, lengths):
            if n and q is not None:
                out.append((q, t, boxes[at:at + n], picks[at:at + n]))
            at += n
        return out

    @staticmethod
    def _fast(text: bytes, bodies: list[Any]) -> tuple[list[int], list[Any], list[int], np.ndarray, np.ndarray] | None:
        ends = np.cumsum(np.fromiter(map(len, bodies), np.int64, len(bodies)) + 1).tolist()
        starts = [0] + ends[:-1]
        counts = [[text.count(k, a, e) for k in _DET_KEYS] for a, e in zip(starts, ends)]
        if any(c[0] != 1 or c[1] != 1 or c[2] != c[3] for c in counts):
            return None
        ts, seqs = _DET_T_RE.findall(text), _DET_SEQ_RE.findall(text)
        boxes, picks = _BOX_RE.findall(text), _PICK_RE.findall(text)
        lengths = [c[2] for c in counts]
        if (len(ts) != len(bodies) or len(seqs) != len(bodies) or len(boxes) != sum(lengths) or len(picks) != len(boxes)
                or any(b.count(b",") != 3 for b in boxes) or any(p.count(b",") != 1 for p in picks)):
            return None
        try:
            fb = _floats(boxes).reshape(-1, 4)
            fp = _floats(picks).reshape(-1, 2)
        except ValueError:
            return None
        return list(map(int, ts)), list(map(int, seqs)), lengths, fb, fp

    @staticmethod
    def _slow(bodies: list[Any], skip: Callable[[str, int, str], None]
              ) -> tuple[list[int], list[Any], list[int], np.ndarray, np.ndarray]:
        ts, seqs, lengths, boxes, picks = [], [], [], [], []
        for body in bodies:
            try:
                d = loads(body)
                check_fields(DETECTIONS_TOPIC, d)
                t = int(d["frame_t_ns"])
                targets = d.get("targets") or []
                bs = [[float(v) for v in x["box"]] for x in targets]
                ps = [[float(v) for v in x["picking_point"]] for x in targets]
            except ValueError as e:
                skip(DETECTIONS_TOPIC, None, str(e))
                continue
            ts.append(t)
            seqs.append(d.get("seq"))
            lengths.append(len(bs))
            boxes += bs
            picks += ps
        return (ts, seqs, lengths, np.asarray(boxes, np.float32).reshape(-1, 4),
                np.asarray(picks, np.float32).reshape(-1, 2))

    def flush(self) -> None:
        import rerun as rr

        if not self.t:
            return
        flat = np.concatenate(self.boxes)
        picks = np.concatenate(self.picks)
        idx = [time_col(self.t)]
        rr.send_columns("camera/image/targets", indexes=idx, recording=self.rec,
                        columns=rr.Boxes2D.columns(half_sizes=flat[:, 2:] / 2, centers=flat[:, :2] + flat[:, 2:] / 2)
                        .partition(self.lengths))
        rr.send_columns("camera/image/picks", indexes=idx, recording=self.rec,
                        columns=rr.Points2D.columns(positions=picks).partition(self.lengths))
        self.t, self.lengths, self.boxes, self.picks = [], [], [], []


def _floats(parts: list[bytes]) -> np.ndarray:
    """The comma-separated numbers of ``parts`` as float32, each parsed as
    ``json`` does (to float64, then rounded)."""
    if not parts:
        return np.empty(0, np.float32)
    items = b",".join(parts).split(b",")
    return np.fromiter(map(float, items), np.float64, len(items)).astype(np.float32)
