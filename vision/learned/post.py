"""Network maps -> shoot instances, picking points and targets (numpy/OpenCV).

The network gives, at half its input resolution, a foreground logit and the
logit of a seed map, high inside each shoot and low where shoots meet:
either each shoot's distance to its own outline as a fraction of that
shoot's largest (``seed_map = "outline"``: 1 on the centre line, 0 at the
outline, so a shoot of several lobes, a bud and two leaves, has a peak in
each), or its geodesic closeness to the shoot's centre (``"centre"``: 1 at
the centre, 0 at the shoot's far ends, one peak per shoot). Both go through
the same steps. The maps are brought to the input resolution (bilinear), and

* the **cores** (foreground with seed value >= ``core``) are the seeds:
  two touching shoots meet at a low value, so their cores stay apart;
* every foreground pixel joins the nearest core of its own foreground
  component (``cv2.distanceTransformWithLabels``); a foreground component with
  no core becomes one instance of its own;
* the **picking point** is the stem end of the instance's main axis: the
  major axis of its second moments, oriented down the image (the camera looks
  at the canopy with the stems below the shoots; nearly round instances,
  axis ratio < 1.3, take straight down), at the instance's farthest pixel
  along it;
* the confidence is the instance's mean foreground probability.

Geometry is measured at the input resolution and scaled to the frame, so
``targets`` (the runtime's fast path) and ``analyse`` agree exactly; the label
image is the input-resolution labels scaled up (nearest) to the frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from teapluck.vocab.targets import Target


@dataclass(frozen=True)
class PostParams:
    fg: float = 0.6  # foreground probability threshold
    core: float = 0.6  # seed-map threshold of the seeds
    min_px: int = 40  # smallest instance, in input-resolution pixels


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def instances(maps: np.ndarray, size: tuple[int, int], p: PostParams = PostParams()
              ) -> tuple[np.ndarray, np.ndarray]:
    """(int32 instance labels, float32 foreground probability), both of
    ``size`` = (width, height) of the network input's valid part."""
    w, h = size
    fgl = cv2.resize(maps[0], (maps.shape[2] * 2, maps.shape[1] * 2), interpolation=cv2.INTER_LINEAR)[:h, :w]
    dtl = cv2.resize(maps[1], (maps.shape[2] * 2, maps.shape[1] * 2), interpolation=cv2.INTER_LINEAR)[:h, :w]
    prob = _sigmoid(fgl).astype(np.float32)
    fg = (fgl > np.log(p.fg / (1 - p.fg))).astype(np.uint8)
    core = fg & (dtl > np.log(p.core / (1 - p.core))).astype(np.uint8)
    n_comp, comp = cv2.connectedComponents(fg, connectivity=8)
    n_core, seeds = cv2.connectedComponents(core, connectivity=8)
    labels = np.zeros((h, w), np.int32)
    if n_core > 1:
        _, near = cv2.distanceTransformWithLabels(1 - core, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_CCOMP)
        # DIST_LABEL_CCOMP numbers the zero-pixel components itself; map them to the seed numbering
        ys, xs = np.nonzero(core)
        lut = np.zeros(int(near.max()) + 1, np.int32)
        lut[near[ys, xs]] = seeds[ys, xs]
        labels = np.where(fg > 0, lut[near], 0).astype(np.int32)
        seed_comp = np.zeros(n_core, np.int32)
        seed_comp[seeds[ys, xs]] = comp[ys, xs]
        labels[seed_comp[labels] != comp] = 0  # a pixel never joins a core of another component
    with_core = np.zeros(n_comp, bool)
    with_core[comp[core > 0]] = True
    orphan = (~with_core[comp]) & (fg > 0)
    if orphan.any():
        base = int(labels.max())
        labels[orphan] = base + comp[orphan]
    # renumber 1..n in first-pixel order, dropping tiny pieces
    cnt = np.bincount(labels.ravel())
    keep = cnt >= p.min_px
    keep[0] = False
    lut = np.zeros(len(cnt), np.int32)
    lut[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    return lut[labels], prob


def _frame(v: float, factor: float) -> float:
    """An input-resolution pixel coordinate in frame pixels (pixel centres map to pixel centres)."""
    return (v + 0.5) * factor - 0.5


def targets_of(labels: np.ndarray, prob: np.ndarray, factor: float, min_area: int, max_area: int
               ) -> tuple[list[Target], list[int]]:
    """Targets (frame coordinates: input-resolution geometry times
    ``factor``) and their labels, for instances with ``min_area <= area <=
    max_area`` frame pixels."""
    n = int(labels.max())
    if n == 0:
        return [], []
    out: list[Target] = []
    labs: list[int] = []
    flat = labels.ravel()
    nz = np.flatnonzero(flat)
    order = nz[np.argsort(flat[nz], kind="stable")]
    bounds = np.searchsorted(flat[order], np.arange(1, n + 2))
    w = labels.shape[1]
    psum = np.bincount(flat, weights=prob.ravel(), minlength=n + 1)
    f2 = factor * factor
    for k in range(1, n + 1):
        idx = order[bounds[k - 1]:bounds[k]]
        area = int(round(len(idx) * f2))
        if not (min_area <= area <= max_area):
            continue
        ys, xs = np.divmod(idx, w)
        xs_f, ys_f = xs.astype(np.float64), ys.astype(np.float64)
        cx, cy = xs_f.mean(), ys_f.mean()
        dx, dy = xs_f - cx, ys_f - cy
        cov = np.array([[np.mean(dx * dx), np.mean(dx * dy)], [np.mean(dx * dy), np.mean(dy * dy)]])
        evals, evecs = np.linalg.eigh(cov)
        ax = evecs[:, 1]
        if evals[1] <= 1.69 * max(evals[0], 1e-9):  # axis ratio < 1.3: straight down
            ax = np.array([0.0, 1.0])
        elif ax[1] < 0 or (ax[1] == 0 and ax[0] < 0):
            ax = -ax
        reach = float(np.max(dx * ax[0] + dy * ax[1])) + 0.5
        px, py = cx + ax[0] * reach, cy + ax[1] * reach
        x0, x1, y0, y1 = int(xs.min()), int(xs.max()) + 1, int(ys.min()), int(ys.max()) + 1
        box = (int(x0 * factor), int(y0 * factor), max(1, int(round((x1 - x0) * factor))),
               max(1, int(round((y1 - y0) * factor))))
        out.append(Target(box=box, area=area, centroid=(_frame(cx, factor), _frame(cy, factor)),
                          picking_point=(_frame(px, factor), _frame(py, factor)),
                          confidence=float(psum[k] / len(idx))))
        labs.append(k)
    return out, labs
