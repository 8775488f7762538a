"""Instance-level scores: one target per labelled shoot, one to one.

The finger plucks one stem per target, so a target counts only when it pairs
up with a shoot of its own:

* **IoU matching**: the (target x shoot) intersection table of one image comes
  from a single ``np.bincount`` over the combined label image (target index x
  shoot index), not from per-pair mask loops. Pairs with IoU >= the threshold
  are matched greedily by IoU (highest first; ties by target, then shoot
  order), each target and each shoot used at most once.
* **Picking-point hit**: the picking point is what the finger acts on, so pick
  matching looks at points only (the masks are judged by the IoU scores). A
  target's point is eligible for a shoot when its distance to that shoot's
  outline is at most ``0.35 * sqrt(shoot area)`` px (inside the outline counts
  as 0); eligible pairs are matched one to one, greedily by that distance
  relative to the limit. A matched target is a hit: pick recall = hit shoots /
  shoots, pick precision = hit targets / targets.
* **Mask AP50**, COCO style: per image, targets in falling confidence take the
  unmatched shoot of highest IoU >= 0.5; over all images of a group the
  targets are ranked by confidence and the precision envelope is read at the
  101 recall points 0, 0.01, ..., 1.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

PICK_FACTOR = 0.35  # pick distance limit, as a fraction of sqrt(shoot area)


@dataclass
class Table:
    """Pixel overlaps of one image's targets (rows) and shoots (columns)."""

    inter: np.ndarray  # T x S intersection pixel counts
    target_area: np.ndarray  # T
    shoot_area: np.ndarray  # S

    def iou(self) -> np.ndarray:
        union = self.target_area[:, None] + self.shoot_area[None, :] - self.inter
        return np.where(union > 0, self.inter / np.maximum(union, 1), 0.0)


def target_index_image(labels: np.ndarray, target_labels: tuple[int, ...] | list[int]) -> np.ndarray:
    """int32 image: k where a pixel belongs to ``target_labels[k-1]``, else 0
    (pixels of labels that are no target count as background)."""
    top = int(labels.max()) if labels.size else 0
    if not target_labels or top <= 0:
        return np.zeros(labels.shape, np.int32)
    lut = np.zeros(max(top, max(target_labels)) + 1, np.int32)
    for k, lab in enumerate(target_labels, 1):
        if lab > 0:
            lut[lab] = k
    return lut[np.clip(labels, 0, None)]


def shoot_boxes(shoots: list[np.ndarray]) -> np.ndarray:
    """S x 4 (x, y, w, h) bounding boxes of the shoot masks."""
    return np.array([cv2.boundingRect(s) for s in shoots], np.int64).reshape(-1, 4)


def overlap_table(tidx: np.ndarray, n_targets: int, shoots: list[np.ndarray],
                  boxes: np.ndarray | None = None) -> Table:
    """Intersections of targets (``tidx`` from :func:`target_index_image`) and
    shoot masks. Shoots are painted into one label image and counted with one
    bincount; where outlines overlap (rare), the covered-twice pixels of the
    shoots painted over are added from their own boxes, so the table is exact."""
    s_n = len(shoots)
    boxes = shoot_boxes(shoots) if boxes is None else boxes
    gt = np.zeros(tidx.shape, np.int32)
    area = np.zeros(s_n, np.int64)
    for j, (s, (x, y, w, h)) in enumerate(zip(shoots, boxes), 1):
        crop = s[y:y + h, x:x + w] > 0
        area[j - 1] = int(np.count_nonzero(crop))
        gt[y:y + h, x:x + w][crop] = j
    comb = tidx.astype(np.int64) * (s_n + 1) + gt
    tab = np.bincount(comb.ravel(), minlength=(n_targets + 1) * (s_n + 1)).reshape(n_targets + 1, s_n + 1)
    inter = tab[1:, 1:].astype(np.int64)
    painted = tab[:, 1:].sum(axis=0)
    for j in np.nonzero(painted < area)[0]:  # pixels of shoot j painted over by a later shoot
        x, y, w, h = boxes[j]
        crop = (shoots[j][y:y + h, x:x + w] > 0) & (gt[y:y + h, x:x + w] != j + 1)
        inter[:, j] += np.bincount(tidx[y:y + h, x:x + w][crop], minlength=n_targets + 1)[1:]
    target_area = np.bincount(tidx.ravel(), minlength=n_targets + 1)[1:].astype(np.int64)
    return Table(inter, target_area, area)


def greedy_match(score: np.ndarray, eligible: np.ndarray, descending: bool = True) -> list[tuple[int, int]]:
    """One-to-one pairs (row, col) among ``eligible`` ones, best ``score``
    first (ties: lower row, then lower column), each row and column once."""
    rows, cols = np.nonzero(eligible)
    if len(rows) == 0:
        return []
    key = -score[rows, cols] if descending else score[rows, cols]
    order = np.lexsort((cols, rows, key))
    used_r, used_c, out = set(), set(), []
    for i in order:
        r, c = int(rows[i]), int(cols[i])
        if r in used_r or c in used_c:
            continue
        used_r.add(r)
        used_c.add(c)
        out.append((r, c))
    return out


def match_iou(iou: np.ndarray, thr: float) -> list[tuple[int, int]]:
    """Greedy one-to-one IoU matching at IoU >= ``thr``."""
    return greedy_match(iou, (iou >= thr) & (iou > 0))


def outline_distances(points: np.ndarray, shoots: list[np.ndarray], boxes: np.ndarray,
                      limit: np.ndarray) -> np.ndarray:
    """T x S distance (px) of each point to each shoot's outline, 0 inside;
    +inf where it is surely beyond that shoot's ``limit`` (box test first)."""
    t_n, s_n = len(points), len(shoots)
    d = np.full((t_n, s_n), np.inf)
    if t_n == 0 or s_n == 0:
        return d
    px, py = points[:, 0:1], points[:, 1:2]
    x0, y0 = boxes[:, 0][None, :], boxes[:, 1][None, :]
    x1, y1 = x0 + boxes[:, 2][None, :] - 1, y0 + boxes[:, 3][None, :] - 1
    dx = np.maximum(np.maximum(x0 - px, px - x1), 0)
    dy = np.maximum(np.maximum(y0 - py, py - y1), 0)
    near = np.hypot(dx, dy) <= limit[None, :]
    for j in np.unique(np.nonzero(near)[1]):
        x, y, w, h = boxes[j]
        cnts, _ = cv2.findContours(np.ascontiguousarray(shoots[j][y:y + h, x:x + w] > 0).astype(np.uint8),
                                   cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        for i in np.nonzero(near[:, j])[0]:
            p = (float(points[i, 0] - x), float(points[i, 1] - y))
            best = max(cv2.pointPolygonTest(c, p, True) for c in cnts)
            d[i, j] = max(0.0, -best)
    return d


def match_picks(points: np.ndarray, shoots: list[np.ndarray], boxes: np.ndarray,
                shoot_area: np.ndarray, factor: float = PICK_FACTOR) -> list[tuple[int, int]]:
    """One-to-one (target, shoot) pairs whose picking point lies within
    ``factor * sqrt(area)`` of the shoot's outline, nearest (relative) first."""
    limit = factor * np.sqrt(shoot_area.astype(np.float64))
    d = outline_distances(points, shoots, boxes, limit)
    rel = d / np.maximum(limit, 1e-9)[None, :]
    return greedy_match(rel, d <= limit[None, :], descending=False)


def ap_flags(iou: np.ndarray, confidence: np.ndarray, thr: float = 0.5) -> np.ndarray:
    """COCO's per-image assignment: targets in falling confidence each take
    the unmatched shoot of highest IoU >= ``thr``; True where a target did."""
    t_n = iou.shape[0]
    tp = np.zeros(t_n, bool)
    if t_n == 0 or iou.shape[1] == 0:
        return tp
    free = np.ones(iou.shape[1], bool)
    for i in np.argsort(-confidence, kind="stable"):
        cand = np.where(free & (iou[i] >= thr), iou[i], -1.0)
        j = int(np.argmax(cand))
        if cand[j] >= thr:
            tp[i] = True
            free[j] = False
    return tp


def average_precision(confidence: np.ndarray, tp: np.ndarray, n_shoots: int) -> float:
    """COCO 101-point interpolated AP of ranked detections (pooled)."""
    if n_shoots <= 0 or len(confidence) == 0:
        return 0.0
    order = np.argsort(-np.asarray(confidence, np.float64), kind="mergesort")
    hits = np.asarray(tp, bool)[order]
    ctp = np.cumsum(hits)
    cfp = np.cumsum(~hits)
    recall = ctp / n_shoots
    prec = ctp / np.maximum(ctp + cfp, 1)
    prec = np.maximum.accumulate(prec[::-1])[::-1]  # envelope: best precision at this recall or above
    idx = np.searchsorted(recall, np.linspace(0.0, 1.0, 101), side="left")
    return float(np.where(idx < len(prec), prec[np.minimum(idx, len(prec) - 1)], 0.0).mean())


@dataclass
class ImageMatch:
    """Everything the instance scores and the overlays need of one image."""

    table: Table
    match_50: list[tuple[int, int]]
    match_25: list[tuple[int, int]]
    picks: list[tuple[int, int]]
    ap_tp: np.ndarray  # per target: a true positive of COCO's AP50 assignment
    confidence: np.ndarray  # per target


def match_image(tidx: np.ndarray, confidence: np.ndarray, picking_points: np.ndarray,
                shoots: list[np.ndarray]) -> ImageMatch:
    """All instance matchings of one image (targets as in :func:`target_index_image`)."""
    t_n = len(confidence)
    boxes = shoot_boxes(shoots)
    tab = overlap_table(tidx, t_n, shoots, boxes)
    iou = tab.iou()
    picks = match_picks(np.asarray(picking_points, np.float64).reshape(-1, 2), shoots, boxes, tab.shoot_area)
    return ImageMatch(tab, match_iou(iou, 0.5), match_iou(iou, 0.25), picks,
                      ap_flags(iou, np.asarray(confidence, np.float64)), np.asarray(confidence, np.float64))
