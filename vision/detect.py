"""Mask -> targets: clean-up, connected components, picking points.

Clean-up is a morphological opening (removes speckle smaller than
``open_px``) followed by an optional closing (``close_px``, bridges hairline
gaps inside a leaf). Components are 8-connected and kept when
``min_area <= area <= max_area`` (area after clean-up, in pixels).

Picking point
-------------
Two estimates (``pick=``). ``below`` (default, unchanged from issue 2 so
recorded logs replay exactly): the centroid's column, ``stem_offset_px``
below the region's lowest row. ``axis``: the finger grips the stem just below the shoot. The stem is not visible in
the mask, so it is extrapolated from the region's shape: the shoot's main
axis is the major axis of the region's second moments, oriented to point down
the image (y grows downwards: the camera looks at the canopy with the stems
below the shoots). When the region is nearly round (axis ratio < 1.3) the
axis is taken as straight down. The picking point lies on that axis through
the centroid, level with the region's farthest pixel along it, plus ``max(stem_offset_px,
0.12 * length)`` further along it, where ``length`` is the region's extent
along the axis -- i.e. a little below the base of the bud and young leaves.

Confidence
----------
For the colour-rule pipeline the confidence is a shape prior in [0, 1]: small
regions (near ``min_area``) and ragged ones (low fill of their box) score
low. A fitted region classifier (:mod:`teapluck.vision.model`) replaces it by
a calibrated probability.

Order is deterministic: top-to-bottom, then left-to-right by box.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from teapluck.vision.targets import Target


@dataclass(frozen=True)
class Region:
    """One kept component before it becomes a :class:`Target`."""

    label: int
    box: tuple[int, int, int, int]
    area: int
    centroid: tuple[float, float]
    axis: tuple[float, float]  # unit vector along the shoot, pointing down
    elongation: float  # major / minor axis (>= 1)
    length: float  # extent along the axis, px
    bottom: tuple[float, float]  # on the axis, level with the farthest pixel
    fill: float  # area / box area
    lowest: float = 0.0  # lowest row of the region (y)


def clean_mask(mask: np.ndarray, open_px: int = 3, close_px: int = 0) -> np.ndarray:
    """Binary 0/1 uint8 mask after opening (and optional closing)."""
    if mask.ndim != 2:
        raise ValueError(f"mask: expected a 2-D array, got shape {mask.shape}")
    if mask.dtype == np.uint8:
        _, m = cv2.threshold(mask, 0, 1, cv2.THRESH_BINARY)
    else:
        m = (mask > 0).astype(np.uint8)
    if open_px > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (open_px, open_px))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    if close_px > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
    return m


def components(m01: np.ndarray) -> tuple[np.ndarray, tuple[int, int], np.ndarray, np.ndarray]:
    """8-connected components of a 0/1 mask, fast: (labels of the crop,
    (x0, y0) of the crop, stats, centroids), stats and centroids in frame
    coordinates, row 0 = background (its stats are those of the crop).

    Equal to ``cv2.connectedComponentsWithStats(m01, 8, CV_32S)`` on every
    foreground row (tested): the crop is the bounding box of the nonzero
    pixels aligned to even coordinates (the block-based BBDT labelling then
    numbers components in the same order), 16-bit labels when the crop cannot
    hold more than 65535 components, and centroids recomputed from the exact
    integer sums so they are the same doubles as on the full frame. OpenCV's
    default labelling with stats at 32 bits costs 7-14 ms per 1080p frame,
    this 1-4 ms (most canopy masks are sparse)."""
    x0, y0, w, h = cv2.boundingRect(m01)
    if w == 0:
        return (np.zeros((0, 0), np.uint16), (0, 0), np.zeros((1, 5), np.int32), np.zeros((1, 2), np.float64))
    w += x0 & 1
    h += y0 & 1
    x0 -= x0 & 1
    y0 -= y0 & 1
    crop = m01[y0:y0 + h, x0:x0 + w]
    lt = cv2.CV_16U if ((w + 1) // 2) * ((h + 1) // 2) < 65535 else cv2.CV_32S
    _, lab, stats, cents = cv2.connectedComponentsWithStatsWithAlgorithm(crop, 8, lt, cv2.CCL_BBDT)
    if x0 or y0:
        stats = stats.copy()
        stats[1:, 0] += x0
        stats[1:, 1] += y0
        ar = stats[1:, 4].astype(np.float64)
        cents = cents.copy()
        cents[1:, 0] = (np.round(cents[1:, 0] * ar) + x0 * ar) / ar
        cents[1:, 1] = (np.round(cents[1:, 1] * ar) + y0 * ar) / ar
    return lab, (x0, y0), stats, cents


def full_labels(lab: np.ndarray, off: tuple[int, int], shape: tuple[int, int],
                keep: np.ndarray | None = None) -> np.ndarray:
    """int32 label image of the frame from a crop's labels; with ``keep``
    (a per-label lookup table) only those labels, renumbered."""
    out = np.zeros(shape, np.int32)
    if lab.size:
        x0, y0 = off
        h, w = lab.shape
        out[y0:y0 + h, x0:x0 + w] = lab if keep is None else keep[lab]
    return out


def _shape(sub: np.ndarray, x: int, y: int, cx: float, cy: float
           ) -> tuple[tuple[float, float], float, float, tuple[float, float]]:
    ys, xs = np.nonzero(sub)
    dx, dy = xs + (x - cx), ys + (y - cy)
    mxx, myy, mxy = float(np.mean(dx * dx)), float(np.mean(dy * dy)), float(np.mean(dx * dy))
    tr, det = mxx + myy, mxx * myy - mxy * mxy
    disc = max(tr * tr / 4 - det, 0.0) ** 0.5
    l1, l2 = tr / 2 + disc, max(tr / 2 - disc, 1e-9)
    elong = float((l1 / l2) ** 0.5) if l2 > 1e-9 else 99.0
    if elong < 1.3:
        ax = (0.0, 1.0)
    else:
        th = 0.5 * np.arctan2(2 * mxy, mxx - myy)
        ax = (float(np.cos(th)), float(np.sin(th)))
        if ax[1] < 0 or (ax[1] == 0 and ax[0] < 0):
            ax = (-ax[0], -ax[1])
    proj = dx * ax[0] + dy * ax[1]
    pmax = float(proj.max())
    length = float(pmax - proj.min() + 1)
    return ax, min(elong, 99.0), length, (cx + ax[0] * pmax, cy + ax[1] * pmax)


def kept(stats: np.ndarray, min_area: int, max_area: int) -> np.ndarray:
    """Indices (> 0) of the components within the area limits."""
    areas = stats[1:, cv2.CC_STAT_AREA]
    return np.flatnonzero((areas >= min_area) & (areas <= max_area)) + 1


def build_regions(lab: np.ndarray, off: tuple[int, int], stats: np.ndarray, cents: np.ndarray,
                  idx: np.ndarray, shape: bool = True) -> list[Region]:
    """Regions of the components ``idx``. The per-region work is only for
    survivors of the area filter; with ``shape=False`` the second-moment
    fields are not measured (axis straight down, elongation 1, length =
    height, bottom = centroid column at the lowest row) -- enough for the
    ``below`` picking point and the shape confidence."""
    out: list[Region] = []
    if not len(idx):
        return out
    st = stats[idx].tolist()
    ce = cents[idx].tolist()
    x0, y0 = off
    for i, (x, y, w, h, area), (cx, cy) in zip(idx.tolist(), st, ce):
        low = float(y + h - 1)
        if shape:
            sub = lab[y - y0:y - y0 + h, x - x0:x - x0 + w] == i
            ax, elong, length, bottom = _shape(sub, x, y, cx, cy)
        else:
            ax, elong, length, bottom = (0.0, 1.0), 1.0, float(h), (cx, low)
        out.append(Region(i, (x, y, w, h), area, (cx, cy), ax, elong, length, bottom, area / float(w * h), low))
    return out


def regions(m01: np.ndarray, min_area: int, max_area: int, shape: bool = True
            ) -> tuple[np.ndarray, list[Region]]:
    """(int32 label image of the frame, kept regions) of a cleaned 0/1 mask."""
    lab, off, stats, cents = components(m01)
    regs = build_regions(lab, off, stats, cents, kept(stats, min_area, max_area), shape)
    return full_labels(lab, off, m01.shape[:2]), regs


def picking_point(r: Region, stem_offset_px: float = 2.0, method: str = "below") -> tuple[float, float]:
    """``below``: centroid column, ``stem_offset_px`` below the lowest row (the
    default, which the recorded golden logs use); ``axis``: just below the
    base of the region along its downward axis (follows tilted shoots)."""
    if method == "below":
        return (r.centroid[0], r.lowest + stem_offset_px)
    if method != "axis":
        raise ValueError(f"picking point method must be 'below' or 'axis', got {method!r}")
    off = max(stem_offset_px, 0.12 * r.length)
    return (r.bottom[0] + r.axis[0] * off, r.bottom[1] + r.axis[1] * off)


def shape_confidence(r: Region, min_area: int) -> float:
    return float(min(1.0, 0.5 + 0.5 * r.fill) * min(1.0, r.area / (4.0 * max(min_area, 1))))


def to_target(r: Region, confidence: float, stem_offset_px: float = 2.0, pick: str = "below") -> Target:
    px, py = picking_point(r, stem_offset_px, pick)
    return Target(box=r.box, area=r.area, centroid=(round(r.centroid[0], 3), round(r.centroid[1], 3)),
                  picking_point=(round(px, 3), round(py, 3)), confidence=round(float(confidence), 4))


def sort_targets(ts: list[Target]) -> tuple[Target, ...]:
    return tuple(sorted(ts, key=lambda t: (t.box[1], t.box[0], t.box[3], t.box[2])))


def find_targets(mask: np.ndarray, min_area: int = 40, max_area: int = 200_000,
                 open_px: int = 3, stem_offset_px: float = 2.0, close_px: int = 0,
                 pick: str = "below") -> tuple[Target, ...]:
    """Connected regions of ``mask`` (nonzero = tender) within the area limits,
    in a deterministic order (top-to-bottom, then left-to-right by box)."""
    m = clean_mask(mask, open_px, close_px)
    lab, off, stats, cents = components(m)
    regs = build_regions(lab, off, stats, cents, kept(stats, min_area, max_area), shape=pick != "below")
    return sort_targets([to_target(r, shape_confidence(r, min_area), stem_offset_px, pick) for r in regs])
