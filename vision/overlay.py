"""Overlay pictures of instances: what was found, and how it matched.

* Each target: its outline in a colour of its own; filled lightly when it
  matched a labelled shoot at IoU >= 0.5 (lighter still at >= 0.25 only),
  outline only when unmatched. Its picking point is a dot of the same colour
  ringed in white when it is a pick hit, a cross when it is not.
* Labelled shoots (when there are labels): outline green when matched at
  IoU >= 0.5, yellow when matched only at >= 0.25, red when missed.
* A legend with the counts in the top-left corner.
"""
from __future__ import annotations

import cv2
import numpy as np

from teapluck.vision.instances import ImageMatch
from teapluck.vision.stage import Analysis

GREEN, YELLOW, RED, WHITE, BLACK = (0, 220, 0), (0, 230, 255), (0, 0, 255), (255, 255, 255), (0, 0, 0)


def target_colour(k: int) -> tuple[int, int, int]:
    """A distinct, saturated BGR colour for the k-th target (golden-ratio hues,
    avoiding the green/yellow/red of the shoot outlines)."""
    hue = 85 + int((k * 0.618034 % 1.0) * 85)  # OpenCV hue 85..170: cyan, blue, purple, magenta
    hsv = np.uint8([[[hue, 255 if k % 2 else 150, 255]]])
    b, g, r = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


def _boxes_of(tidx: np.ndarray, n: int) -> np.ndarray:
    """n x 4 (x0, y0, x1, y1) inclusive boxes of labels 1..n (empty: x0 > x1)."""
    out = np.zeros((n, 4), np.int64)
    out[:, 0] = out[:, 1] = np.iinfo(np.int64).max
    out[:, 2] = out[:, 3] = -1
    ys, xs = np.nonzero(tidx)
    if len(ys):
        k = tidx[ys, xs] - 1
        np.minimum.at(out[:, 0], k, xs)
        np.minimum.at(out[:, 1], k, ys)
        np.maximum.at(out[:, 2], k, xs)
        np.maximum.at(out[:, 3], k, ys)
    return out


def draw_overlay(bgr: np.ndarray, an: Analysis, shoots: list[np.ndarray],
                 matched: tuple[np.ndarray, ImageMatch | None] | None = None) -> np.ndarray:
    """The overlay picture (BGR uint8, the frame's size). ``matched`` is
    :func:`teapluck.vision.evaluate.match_analysis`'s result, or ``(tidx, None)``
    without labels."""
    from teapluck.vision.evaluate import match_analysis
    from teapluck.vision.instances import target_index_image

    if matched is None:
        matched = match_analysis(an, shoots) if shoots else (target_index_image(an.labels, an.target_labels), None)
    tidx, m = matched
    n = len(an.targets)
    t50 = {t for t, _ in m.match_50} if m else set()
    t25 = {t for t, _ in m.match_25} if m else set()
    s50 = {s for _, s in m.match_50} if m else set()
    s25 = {s for _, s in m.match_25} if m else set()
    tpick = {t for t, _ in m.picks} if m else set()
    out = (bgr.astype(np.float32) * 0.8).astype(np.uint8)  # dim a little so the outlines stand out
    cols = np.array([target_colour(k) for k in range(n)], np.float32).reshape(-1, 3)
    alpha = np.zeros(n + 1, np.float32)
    for k in range(n):
        alpha[k + 1] = 0.45 if k in t50 else (0.25 if k in t25 else 0.0)
    a = alpha[tidx][..., None]
    if n:
        tint = np.vstack([np.zeros((1, 3), np.float32), cols])[tidx]
        out = (out * (1 - a) + tint * a).astype(np.uint8)
    thick = max(1, round(min(bgr.shape[:2]) / 640))
    for j, s in enumerate(shoots):
        colour = GREEN if j in s50 else (YELLOW if j in s25 else RED)
        cnts, _ = cv2.findContours((s > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, cnts, -1, colour, thick + 1, cv2.LINE_AA)
    boxes = _boxes_of(tidx, n)
    for k in range(n):
        x0, y0, x1, y1 = boxes[k]
        if x1 < x0:
            continue
        crop = (tidx[y0:y1 + 1, x0:x1 + 1] == k + 1).astype(np.uint8)
        cnts, _ = cv2.findContours(crop, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE, offset=(int(x0), int(y0)))
        cv2.drawContours(out, cnts, -1, tuple(int(v) for v in cols[k]), thick, cv2.LINE_AA)
    r = 3 + 2 * thick
    for k, t in enumerate(an.targets):
        p = (int(round(t.picking_point[0])), int(round(t.picking_point[1])))
        c = tuple(int(v) for v in cols[k])
        if k in tpick:
            cv2.circle(out, p, r + thick, WHITE, -1, cv2.LINE_AA)
            cv2.circle(out, p, r, c, -1, cv2.LINE_AA)
        else:
            cv2.drawMarker(out, p, BLACK, cv2.MARKER_TILTED_CROSS, 2 * r + 2, thick + 2)
            cv2.drawMarker(out, p, c, cv2.MARKER_TILTED_CROSS, 2 * r, thick)
    lines = [f"targets {n}  shoots {len(shoots)}"]
    if m is not None:
        lines.append(f"IoU>=.5 {len(m.match_50)}  IoU>=.25 {len(m.match_25)}  pick hits {len(m.picks)}")
        lines.append("shoot: green .5  yellow .25  red missed")
    lines.append("target: filled=matched  dot=pick hit  x=miss")
    scale = 0.45 * thick
    for i, text in enumerate(lines):
        y = int((18 + 18 * i) * thick)
        cv2.putText(out, text, (8, y), cv2.FONT_HERSHEY_SIMPLEX, scale, BLACK, thick + 2, cv2.LINE_AA)
        cv2.putText(out, text, (8, y), cv2.FONT_HERSHEY_SIMPLEX, scale, WHITE, thick, cv2.LINE_AA)
    return out
