"""Mask -> targets: clean-up, connected components, picking points.

The picking point is where the stem just below the shoot would be gripped.
With the stem below the shoot in the image (y grows downwards), it is
estimated at the centroid's column, just below the region's lowest row
(``stem_offset_px`` further down, onto the stem).
"""
from __future__ import annotations

import cv2
import numpy as np

from teapluck.vision.targets import Target


def find_targets(mask: np.ndarray, min_area: int = 40, max_area: int = 200_000,
                 open_px: int = 3, stem_offset_px: float = 2.0) -> tuple[Target, ...]:
    """Connected regions of ``mask`` (nonzero = tender) within the area limits,
    in a deterministic order (top-to-bottom, then left-to-right by box)."""
    m = (mask > 0).astype(np.uint8)
    if open_px > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (open_px, open_px))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8)
    out: list[Target] = []
    for i in range(1, n):
        x, y, w, h, area = (int(v) for v in stats[i])
        if area < min_area or area > max_area:
            continue
        cx, cy = float(cents[i][0]), float(cents[i][1])
        bottom = y + h - 1
        fill = area / float(w * h)
        conf = float(min(1.0, 0.5 + 0.5 * fill) * min(1.0, area / (4.0 * min_area)))
        out.append(Target(box=(x, y, w, h), area=area, centroid=(round(cx, 3), round(cy, 3)),
                          picking_point=(round(cx, 3), round(bottom + stem_offset_px, 3)),
                          confidence=round(conf, 4)))
    out.sort(key=lambda t: (t.box[1], t.box[0]))
    return tuple(out)
