"""Mask -> targets: clean-up, connected components, picking points.

Clean-up is a morphological opening (removes speckle smaller than
``open_px``) followed by an optional closing (``close_px``, bridges hairline
gaps inside a leaf). Components are 8-connected and kept when
``min_area <= area <= max_area`` (area after clean-up, in pixels).

Picking point
-------------
Two estimates (``pick=``). ``below`` (default, unchanged from the first version so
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

from teapluck.vision.segment import compiled_kernels
from teapluck.vocab.targets import Target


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
    """The mask after opening (and optional closing); nonzero = foreground.
    A uint8 mask keeps its values (0/1 or 0/255: the morphology works on any,
    see :func:`_morph`; without morphology it is returned as it is), any
    other dtype becomes 0/1 uint8."""
    if mask.ndim != 2:
        raise ValueError(f"mask: expected a 2-D array, got shape {mask.shape}")
    m = mask if mask.dtype == np.uint8 else (mask > 0).astype(np.uint8)
    return _morph(m, open_px, close_px)


def _morph(m: np.ndarray, open_px: int, close_px: int) -> np.ndarray:
    """Opening, then optional closing, with elliptic kernels. On a uint8 mask
    of any nonzero values this is grey-level morphology, whose nonzero
    support is exactly the binary result (erosion is a minimum, dilation a
    maximum), so :func:`clean_mask` skips a 0/1 conversion."""
    if open_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (open_px, open_px)))
    if close_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px)))
    return m


def components(m01: np.ndarray, labels: bool = True
               ) -> tuple[np.ndarray, tuple[int, int], np.ndarray, np.ndarray]:
    """8-connected components of a 0/1 (or 0/255) mask, fast: (labels of the
    crop, (x0, y0) of the crop, stats, centroids), stats and centroids in
    frame coordinates, row 0 = background (its stats are those of the crop).

    Equal to ``cv2.connectedComponentsWithStats(m01, 8, CV_32S)`` on every
    foreground row (tested). Why it is faster: OpenCV's labelling with stats
    pays for every pixel of the image, foreground or not, while canopy masks
    are mostly empty (figures: ``benchmarks/README.md``). So

    * with ``labels=False`` the image is cut into *tiles* (:func:`_tiles`)
      separated by at least ``_BAND_GAP`` empty pixel pairs (components
      cannot cross an empty gap), each labelled on the bounding box of its
      foreground. Stats rows then come tile by tile (bands top to bottom,
      tiles left to right): the same rows as OpenCV's, in another
      deterministic order.
    * labels are 16-bit when the crop holds fewer than 65535 foreground
      pixels (BBDT makes at most one provisional label per foreground
      block, so they cannot overflow), else 32-bit;
    * centroids are recomputed from the exact integer sums so they are the
      same doubles as on the full frame;
    * with ``labels=False`` and numba present, a compiled run-based
      labelling (:func:`~teapluck.vision._kernel.component_stats`) replaces
      the tiles: the same rows again, faster on dense canopy masks, where
      tiles cannot help because one tile holds everything.

    With ``labels=False`` only stats and centroids are computed (the
    runtime's path: the ``below`` picking point needs no label image) and
    the returned label crop is empty. With ``labels=True`` the crop is the
    bounding box of the foreground aligned to even coordinates, so OpenCV's
    block-based labelling (BBDT, 2x2 blocks) sees the same block grid and
    numbers components as on the whole frame."""
    if labels:
        x0, y0, w, h = _even_rect(m01)
        if w == 0:
            return _EMPTY_LABELS, (0, 0), np.zeros((1, 5), np.int32), np.zeros((1, 2), np.float64)
        lab, stats, cents = _label(m01[y0:y0 + h, x0:x0 + w], x0, y0)
        return lab, (x0, y0), stats, cents
    kernels = compiled_kernels()
    if kernels is not None and m01.dtype == np.uint8:
        st, ce = kernels.component_stats(*_run_inputs(m01))
        return _EMPTY_LABELS, (0, 0), st, ce
    parts_s, parts_c = [np.zeros((1, 5), np.int32)], [np.zeros((1, 2), np.float64)]
    for tx0, ty0, tx1, ty1 in _tiles(m01):
        sub = m01[ty0:ty1, tx0:tx1]
        x0, y0, w, h = _even_rect(sub)
        _, st, ce = _label(sub[y0:y0 + h, x0:x0 + w], tx0 + x0, ty0 + y0)
        parts_s.append(st[1:])
        parts_c.append(ce[1:])
    return _EMPTY_LABELS, (0, 0), np.concatenate(parts_s), np.concatenate(parts_c)


_BAND_GAP = 8  # empty pixel pairs that separate tiles (narrower gaps: a call costs more than the pixels)
_EMPTY_LABELS = np.zeros((0, 0), np.uint16)


def _run_inputs(m01: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the compiled labelling takes: the mask C-contiguous, its rows as
    uint64 words (empty when the width is not a multiple of 8) and which
    rows hold foreground (all, for such widths)."""
    m = np.ascontiguousarray(m01)
    h, w = m.shape
    if w % 8 == 0 and h:
        words = m.view(np.uint64)
        return m, words, words.max(axis=1) != 0
    return m, _NO_WORDS, np.ones(h, np.bool_)


_NO_WORDS = np.zeros((0, 0), np.uint64)


def _even_rect(m: np.ndarray) -> tuple[int, int, int, int]:
    """Bounding box of the nonzero pixels, grown to start on even coordinates."""
    x0, y0, w, h = cv2.boundingRect(m)
    if w == 0:
        return 0, 0, 0, 0
    return x0 - (x0 & 1), y0 - (y0 & 1), w + (x0 & 1), h + (y0 & 1)


def _label(crop: np.ndarray, x0: int, y0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BBDT labelling with stats of a crop at (x0, y0), stats and centroids
    moved to frame coordinates."""
    lt = cv2.CV_16U if cv2.countNonZero(crop) < 65535 else cv2.CV_32S
    _, lab, stats, cents = cv2.connectedComponentsWithStatsWithAlgorithm(crop, 8, lt, cv2.CCL_BBDT)
    if x0 or y0:
        stats = stats.copy()
        stats[1:, 0] += x0
        stats[1:, 1] += y0
        ar = stats[1:, 4].astype(np.float64)
        cents = cents.copy()
        cents[1:, 0] = (np.round(cents[1:, 0] * ar) + x0 * ar) / ar
        cents[1:, 1] = (np.round(cents[1:, 1] * ar) + y0 * ar) / ar
    return lab, stats, cents


def _runs(occ: np.ndarray, n: int) -> list[tuple[int, int]]:
    """[(start, stop)) pixel ranges covering the occupied pairs ``occ``
    (one flag per pixel pair of an axis of length ``n``), split where
    ``_BAND_GAP`` or more pairs are empty."""
    nz = np.flatnonzero(occ)
    if not len(nz):
        return []
    cut = np.flatnonzero(np.diff(nz) > _BAND_GAP)
    starts = np.concatenate(([nz[0]], nz[cut + 1]))
    ends = np.concatenate((nz[cut], [nz[-1]]))
    return [(2 * int(a), min(n, 2 * int(b) + 2)) for a, b in zip(starts, ends)]


def _pair_occupancy(v: np.ndarray) -> np.ndarray:
    """Per pixel pair of a 1-D occupancy vector: any set (odd tail included)."""
    n = len(v)
    occ = v[: n - (n & 1)].reshape(-1, 2).max(axis=1) != 0
    return np.append(occ, bool(v[-1])) if n & 1 else occ


def _tiles(m: np.ndarray) -> list[tuple[int, int, int, int]]:
    """(x0, y0, x1, y1) tiles holding all the foreground of ``m``, separated
    from each other by at least ``_BAND_GAP`` empty pixel pairs, so no
    component crosses a tile border; all start on even coordinates.

    Horizontal bands of row pairs, read as 64-bit words when the width
    allows (far cheaper than ``cv2.reduce`` along rows), then column runs
    inside each band. (Cutting deeper, XY-cut style, costs more in calls
    than it saves in labelling.)"""
    h, w = m.shape
    if h < 2:
        rows = np.array([bool(m.max())] if m.size else [], bool)
    else:
        pairs = h // 2
        body = m[: 2 * pairs]
        if w % 4 == 0 and body.flags.c_contiguous:
            rows = body.reshape(pairs, 2 * w).view(np.uint64).max(axis=1) != 0
        else:
            rows = body.reshape(pairs, 2 * w).max(axis=1) != 0
        if h & 1:
            rows = np.append(rows, bool(m[-1].max()))
    return [(x0, y0, x1, y1) for y0, y1 in _runs(rows, h)
            for x0, x1 in _runs(_pair_occupancy(m[y0:y1].max(axis=0)), w)]


def full_labels(lab: np.ndarray, off: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
    """int32 label image of the frame from a crop's labels."""
    out = np.zeros(shape, np.int32)
    if lab.size:
        x0, y0 = off
        h, w = lab.shape
        out[y0:y0 + h, x0:x0 + w] = lab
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
    return float(_shape_prior(r.fill, r.area, min_area))


def _shape_prior(fill, area, min_area: int):  # noqa: ANN001, ANN202 - floats or float64 arrays alike
    """The linear rule's confidence: low for small regions (near
    ``min_area``) and ragged ones (low fill of their box)."""
    return np.minimum(1.0, 0.5 + 0.5 * fill) * np.minimum(1.0, area / (4.0 * max(min_area, 1)))


def to_target(r: Region, confidence: float, stem_offset_px: float = 2.0, pick: str = "below") -> Target:
    px, py = picking_point(r, stem_offset_px, pick)
    return Target(box=r.box, area=r.area, centroid=(round(r.centroid[0], 3), round(r.centroid[1], 3)),
                  picking_point=(round(px, 3), round(py, 3)), confidence=round(float(confidence), 4))


def target_order(t: Target) -> tuple:
    """Sort key of targets: top-to-bottom, then left-to-right by box, then
    box size, area and centroid (never the label number)."""
    return (t.box[1], t.box[0], t.box[3], t.box[2], t.area, t.centroid[0], t.centroid[1])


def sort_targets(ts: list[Target]) -> tuple[Target, ...]:
    return tuple(sorted(ts, key=target_order))


def find_targets(mask: np.ndarray, min_area: int = 40, max_area: int = 200_000,
                 open_px: int = 3, stem_offset_px: float = 2.0, close_px: int = 0,
                 pick: str = "below") -> tuple[Target, ...]:
    """Connected regions of ``mask`` (nonzero = tender) within the area limits,
    in a deterministic order (top-to-bottom, then left-to-right by box)."""
    shape = pick != "below"
    m = clean_mask(mask, open_px, close_px)  # 0/255 in, nonzero = foreground throughout
    lab, off, stats, cents = components(m, labels=shape)
    idx = kept(stats, min_area, max_area)
    if not shape:
        return _targets_below(stats[idx], cents[idx], min_area, stem_offset_px)
    regs = build_regions(lab, off, stats, cents, idx, shape=True)
    return sort_targets([to_target(r, shape_confidence(r, min_area), stem_offset_px, pick) for r in regs])


def _targets_below(st: np.ndarray, ce: np.ndarray, min_area: int, stem_offset_px: float) -> tuple[Target, ...]:
    """``below`` targets straight from the stats rows, without a
    :class:`Region` per component: a canopy frame can hold a hundred regions
    and the per-object path costs ~40 us each. Same numbers as
    :func:`to_target` with :func:`shape_confidence` (the same float64
    operations; rounding stays Python's ``round``), the order of
    :func:`sort_targets` (y, x, h, w of the box), ties broken by area and
    centroid rather than by label, as tiles number their labels apart."""
    if not len(st):
        return ()
    order = np.lexsort((ce[:, 1], ce[:, 0], st[:, 4], st[:, 2], st[:, 3], st[:, 0], st[:, 1]))
    st, ce = st[order], ce[order]
    area = st[:, 4].astype(np.float64)
    fill = area / (st[:, 2] * st[:, 3]).astype(np.float64)
    conf = _shape_prior(fill, area, min_area)
    low = (st[:, 1] + st[:, 3] - 1).astype(np.float64) + stem_offset_px
    return tuple(
        Target(box=(x, y, w, h), area=a, centroid=(round(cx, 3), round(cy, 3)),
               picking_point=(round(cx, 3), round(py, 3)), confidence=round(c, 4))
        for (x, y, w, h, a), (cx, cy), py, c in zip(st.tolist(), ce.tolist(), low.tolist(), conf.tolist()))
