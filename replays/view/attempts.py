"""Attempts and targets in the Rerun view: what the machine went for, and how
each attempt ended.

* ``camera/image/target`` -- the target being plucked (cyan, thick, labelled
  with its attempt) and ``camera/image/others`` -- the frame's other
  detections, dimmed, from the positioner command (when
  ``camera/image/targets``, the plain detections, is emptied) to the
  attempt's end (when both are emptied: the next detections, without the
  shoot that came off, show what is left).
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


def log_styles(rec: Any) -> None:
    """The static colours and line widths (negative radii: UI points, the
    same on any camera resolution) of the detections, the dimmed others and
    the target. Static, since static data shadows any per-row value."""
    import rerun as rr

    for entity, colour, radius in (("camera/image/targets", BOX_COLOUR, -1.0),
                                   ("camera/image/others", DIMMED_COLOUR, -1.0),
                                   ("camera/image/target", CHOSEN_COLOUR, -2.5)):
        rr.log(entity, rr.Boxes2D.from_fields(colors=[colour], radii=[radius]), static=True, recording=rec)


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
        t = int(d["t_ns"]) + 1  # 1 ns after the detections they restyle (same dispatch): they come after
        idx = self._index(t, n)
        self._boxes("camera/image/targets", idx, np.empty((0, 4), np.float32))  # the frame's detections ...
        self._boxes("camera/image/others", idx, np.delete(boxes, i, axis=0))  # ... dimmed, but the target
        self._boxes("camera/image/target", idx, boxes[i:i + 1], f"attempt {n}")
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
            number=[int(n)], outcome=[outcome], clamped_at_n=[float(d.get("clamp_force_n") or 0.0)],
            peak_force_n=[float(d.get("peak_force_n") or 0.0)], pull_mm=[float(d.get("pull_mm") or 0.0)],
            detail=[str(d.get("detail") or "")]))
        rr.send_columns("attempts/table5", indexes=idx, recording=self.rec, columns=rr.TextDocument.columns(
            text=[f"**Table 5 after attempt {n}**\n\n" + table5_markdown(self.counts)], media_type=["text/markdown"]))
        if self.current is not None:  # the attempt is over: its boxes go (the next detections show what is left)
            for entity in ("camera/image/target", "camera/image/others"):
                self._boxes(entity, [self._time(t)], np.empty((0, 4), np.float32))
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

    def _boxes(self, entity: str, idx: list[Any], boxes: np.ndarray, label: str | None = None) -> None:
        """One row of boxes (x, y, w, h); colours and line widths are the
        entity's static style (:func:`log_styles`)."""
        import rerun as rr

        b = np.asarray(boxes, np.float32).reshape(-1, 4)
        kw: dict[str, Any] = {"half_sizes": b[:, 2:] / 2, "centers": b[:, :2] + b[:, 2:] / 2}
        if label is not None:
            kw["labels"] = [label] * len(b)
        rr.send_columns(entity, indexes=idx, recording=self.rec, columns=rr.Boxes2D.columns(**kw).partition([len(b)]))
