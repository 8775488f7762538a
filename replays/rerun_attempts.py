"""Attempts and targets in the Rerun view: what the machine went for, and how
each attempt ended.

* ``camera/image/target`` -- the target being plucked (cyan, thick, labelled
  with its attempt), from the positioner command to the attempt's end;
  ``camera/image/targets`` is logged again at that moment with the frame's
  other detections dimmed, and once more at the attempt's end without the
  plucked shoot's box when it came off.
* ``attempts/table`` -- one row per attempt (``AnyValues``: number, outcome,
  forces, pull, detail) for the dataframe view; ``attempts/table5`` -- the
  run's Table 5 so far, a Markdown ``TextDocument`` updated at every attempt.
* The ``attempt`` timeline (a sequence, 1, 2, ...): each attempt's chosen
  frame with its boxes, its row and Table 5, so that stepping along it goes
  from attempt to attempt. The same rows are on ``run_time`` too.

The chosen target is the detection (of the input that caused the move) whose
picking point maps nearest to where the positioner was sent, through the
logged configuration's homography (:func:`teapluck.runtime.foxglove.nearest_target`).
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np

from teapluck.runtime.foxglove import homography_from_config, nearest_target

CHOSEN_COLOUR = 0x00E5FFFF
DIMMED_COLOUR = 0xBDBDBD80
BOX_COLOUR = 0xFFEA00FF
RECENT = 16  # detections rows (with targets) and frames kept to find the chosen one
OUTCOMES_ORDER = ("success", "clamp_broken", "slipping", "incomplete", "no_target", "fault")


def _media(fmt: str) -> str:
    return {"jpeg": "image/jpeg", "jpg": "image/jpeg", "png": "image/png"}.get(fmt.lower(), f"image/{fmt}")


def table5_markdown(counts: dict[str, int]) -> str:
    """The paper's Table 5 (outcome, count, share) as a Markdown table."""
    total = sum(counts.values())
    rows = ["| outcome | attempts | share |", "|---|---:|---:|"]
    for k in [*OUTCOMES_ORDER, *sorted(set(counts) - set(OUTCOMES_ORDER))]:
        n = counts.get(k, 0)
        rows.append(f"| {k} | {n} | {100 * n / total:.1f} % |" if total else f"| {k} | 0 | - |")
    rows.append(f"| **all** | **{total}** | |")
    return "\n".join(rows)


class Attempts:
    """Follows the converter: detections rows, frames, positioner moves and
    attempt outcomes (in log order), and logs the entities above."""

    def __init__(self, rec: Any, cfg: dict[str, Any]) -> None:
        self.rec = rec
        self.homography = homography_from_config(cfg)
        self.rows: OrderedDict[int, tuple[int, np.ndarray, np.ndarray]] = OrderedDict()  # seq -> frame t, boxes, picks
        self.frames: OrderedDict[int, tuple[str, Any]] = OrderedDict()  # frame t -> (fmt, encoded)
        self.counts: dict[str, int] = {}
        self.current: tuple[int, np.ndarray, int] | None = None  # (frame t, boxes, chosen index)
        self.closed = 0

    # -- what the converter sees --------------------------------------------
    def detections(self, seq: int, frame_t: int, boxes: np.ndarray, picks: np.ndarray) -> None:
        self.rows[seq] = (frame_t, boxes, picks)
        while len(self.rows) > RECENT:
            self.rows.popitem(last=False)

    def frame(self, t_ns: int, fmt: str, data: Any) -> None:
        self.frames[t_ns] = (fmt, data)
        while len(self.frames) > RECENT:
            self.frames.popitem(last=False)

    def positioner(self, d: dict[str, Any]) -> None:
        row = self.rows.get(d.get("seq"))  # type: ignore[arg-type]
        if row is None or not len(row[1]):
            return
        frame_t, boxes, picks = row
        i = nearest_target(self.homography, picks.tolist(), float(d.get("x_mm", 0.0)), float(d.get("y_mm", 0.0)))
        if i is None:
            return
        n = self.closed + 1
        self.current = (frame_t, boxes, i)
        t = int(d["t_ns"])
        idx = self._index(t, n)
        others = np.delete(boxes, i, axis=0)
        self._boxes("camera/image/targets", idx, others, DIMMED_COLOUR, 1.0, None)
        self._boxes("camera/image/target", idx, boxes[i:i + 1], CHOSEN_COLOUR, 3.0, f"attempt {n}")
        got = self.frames.get(frame_t)
        if got is not None:  # the attempt timeline's picture: the frame the target was chosen from
            import rerun as rr

            rr.send_columns("camera/image", indexes=[self._seq(n)], recording=self.rec,
                            columns=rr.EncodedImage.columns(blob=[bytes(got[1])], media_type=[_media(got[0])]))

    def attempt(self, d: dict[str, Any]) -> None:
        import rerun as rr

        self.closed += 1
        n = d.get("attempt") if isinstance(d.get("attempt"), int) else self.closed
        outcome = str(d.get("outcome"))
        self.counts[outcome] = self.counts.get(outcome, 0) + 1
        t = int(d["t_ns"])
        idx = self._index(t, n)
        rr.send_columns("attempts/table", indexes=idx, recording=self.rec, columns=rr.AnyValues.columns(
            number=[int(n)], outcome=[outcome], clamp_force_n=[float(d.get("clamp_force_n") or 0.0)],
            peak_force_n=[float(d.get("peak_force_n") or 0.0)], pull_mm=[float(d.get("pull_mm") or 0.0)],
            detail=[str(d.get("detail") or "")]))
        rr.send_columns("attempts/table5", indexes=idx, recording=self.rec, columns=rr.TextDocument.columns(
            text=[f"**Table 5 after attempt {n}**\n\n" + table5_markdown(self.counts)], media_type=["text/markdown"]))
        if self.current is not None:
            _, boxes, i = self.current
            rr.send_columns("camera/image/target", indexes=[self._time(t)], recording=self.rec,
                            columns=rr.Boxes2D.columns(half_sizes=np.empty((0, 2), np.float32)).partition([0]))
            if outcome in ("success", "incomplete"):  # the shoot came off: its box goes
                self._boxes("camera/image/targets", [self._time(t)], np.delete(boxes, i, axis=0), DIMMED_COLOUR,
                            1.0, None)
            self.current = None

    # -- helpers -------------------------------------------------------------
    def _time(self, t: int) -> Any:
        import rerun as rr

        return rr.TimeColumn("run_time", duration=np.asarray([t], np.int64).astype("timedelta64[ns]"))

    def _seq(self, n: int) -> Any:
        import rerun as rr

        return rr.TimeColumn("attempt", sequence=[int(n)])

    def _index(self, t: int, n: int) -> list[Any]:
        return [self._time(t), self._seq(n)]

    def _boxes(self, entity: str, idx: list[Any], boxes: np.ndarray, colour: int, radius: float,
               label: str | None) -> None:
        import rerun as rr

        b = np.asarray(boxes, np.float32).reshape(-1, 4)
        kw: dict[str, Any] = {"half_sizes": b[:, 2:] / 2, "centers": b[:, :2] + b[:, 2:] / 2,
                              "colors": np.full(len(b), colour, np.uint32), "radii": np.full(len(b), radius, np.float32)}
        if label is not None:
            kw["labels"] = [label] * len(b)
        rr.send_columns(entity, indexes=idx, recording=self.rec, columns=rr.Boxes2D.columns(**kw).partition([len(b)]))
