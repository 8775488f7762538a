"""Vectorised per-region features and a tree-ensemble evaluator for the
colour-region model (no per-region Python loop, no scikit-learn at run
time; the per-region sums and the tree descent run compiled with numba
when it is installed, with the same results as their numpy paths).

Features (:data:`FEATURES`), per kept component of the candidate mask, all
from per-region sums over the component labels of the candidate pixels:
log area, box aspect (w/h), fill (area / box area), log elongation and log
major variance of the second moments, per channel B, G, R (of the
colour-normalised image) the mean, spread, mean minus the frame's mean and
mean minus the mean of its 9x9 surround (contrast with the ring around it:
what carries over to an unseen camera), ExG of the means, mean and spread
of the pixel log-likelihood ratio (the *unsmoothed* per-pixel map:
smoothing is for proposing regions, it flattens exactly the contrast the
classifier needs) and its contrast with the surround, mean |Laplacian|
(texture) absolute and relative to that of the candidates' crop (their
bounding box plus the filter margin, not the whole frame), the HSV means (hue,
saturation, value on OpenCV's 0..180 / 0..255 scales, divided by 255), and
the share and log count of the region's pixels with unsmoothed LLR >= 1 and
>= 2 (a strongly tender core inside a large region whose mean LLR is
diluted by leaf pixels).
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

from teapluck.vision.segment import compiled_kernels

FEATURES = ("log_area", "aspect", "fill", "log_elong", "log_major",
            "mean_b", "std_b", "rel_b", "ring_b", "mean_g", "std_g", "rel_g", "ring_g",
            "mean_r", "std_r", "rel_r", "ring_r", "exg", "mean_llr", "std_llr", "ring_llr", "mean_lap", "rel_lap",
            "mean_h", "mean_s", "mean_v", "frac_llr1", "frac_llr2", "log_n_llr1", "log_n_llr2")
# the per-region sums the features are made of (the compiled pass fills them in this order)
SUMS = ("dx2", "dy2", "dxdy", "px0", "px20", "loc0", "hsv0", "px1", "px21", "loc1", "hsv1",
        "px2", "px22", "loc2", "hsv2", "ll", "ll2", "locl", "lap", "n_llr1", "n_llr2")
RING = 9  # px at the working scale: the local surround a region is compared with


def region_features(img: np.ndarray, llr: np.ndarray, klab: np.ndarray, off: tuple[int, int],
                    stats: np.ndarray, cents: np.ndarray) -> np.ndarray:
    """n x len(FEATURES) features of the kept regions 1..n.

    ``klab`` is the label image of the crop at ``off`` (0 = not kept, k =
    k-th kept region), ``stats``/``cents`` the kept regions' rows (frame
    coordinates), ``img`` (BGR, colour-normalised) and ``llr`` (float
    per-pixel LLR, unsmoothed) frame-sized at the same scale. Only the crop
    is filtered and only the kept regions' pixels are read (HSV is
    converted for those pixels only). ``ring_*``: region mean minus the mean
    over the region's pixels of the :data:`RING` x :data:`RING` box mean, i.e.
    the contrast of the region with its immediate surround."""
    k = len(stats)
    if k == 0:
        return np.zeros((0, len(FEATURES)))
    frame_mean = np.array(cv2.mean(img)[:3])
    ring = RING
    x0, y0 = off
    h, w = klab.shape
    # the crop plus a margin for the filters (so values equal whole-frame filtering)
    mg = ring // 2 + 1
    H, W = img.shape[:2]
    ax0, ay0, ax1, ay1 = max(0, x0 - mg), max(0, y0 - mg), min(W, x0 + w + mg), min(H, y0 + h + mg)
    big = np.ascontiguousarray(img[ay0:ay1, ax0:ax1])
    bw_ = ax1 - ax0
    sel = np.flatnonzero(klab.ravel() > 0)
    lab = klab.ravel()[sel].astype(np.intp)
    ys, xs = np.divmod(sel, w)
    bidx = (ys + (y0 - ay0)) * bw_ + (xs + (x0 - ax0))

    def take(a: np.ndarray) -> np.ndarray:  # region pixels of a (crop+margin)-sized image, float64
        return np.take(a.reshape(len(a) * a.shape[1], -1), bidx, axis=0).astype(np.float64)

    local = cv2.blur(big, (ring, ring), borderType=cv2.BORDER_REFLECT_101)
    pxu = np.take(big.reshape(-1, 3), bidx, axis=0)
    hsv = cv2.cvtColor(pxu.astype(np.uint8, copy=False).reshape(-1, 1, 3), cv2.COLOR_BGR2HSV).reshape(-1, 3)
    lb = np.ascontiguousarray(llr[ay0:ay1, ax0:ax1])
    local_lb = cv2.blur(lb, (ring, ring), borderType=cv2.BORDER_REFLECT_101)
    lapb = cv2.Laplacian(cv2.cvtColor(big, cv2.COLOR_BGR2GRAY), cv2.CV_32F, ksize=3)
    cv2.absdiff(lapb, 0.0, lapb)
    lap_ref = max(float(cv2.mean(lapb)[0]), 1e-3)

    a = stats[:, 4].astype(np.float64)
    bw, bh = stats[:, 2].astype(np.float64), stats[:, 3].astype(np.float64)
    kernels = compiled_kernels()
    if kernels is not None:  # one pass, no per-pixel arrays; the same sums as below, bit for bit
        out = np.zeros((k + 1, len(SUMS)))
        kernels.feature_sums(lab.astype(np.int64, copy=False), xs, ys, bidx.astype(np.int64, copy=False),
                             big.reshape(-1, 3), local.reshape(-1, 3), hsv, lb.ravel(), local_lb.ravel(), lapb.ravel(),
                             np.ascontiguousarray(cents[:, 0]), np.ascontiguousarray(cents[:, 1]), x0, y0, out)
        S = dict(zip(SUMS, out[1:].T))
    else:
        px, loc, ll = pxu.astype(np.float64), take(local), take(lb)[:, 0]
        dx = xs + (x0 - cents[:, 0])[lab - 1]
        dy = ys + (y0 - cents[:, 1])[lab - 1]
        # every per-region sum in one call: one row per summed quantity
        summed = {"dx2": dx * dx, "dy2": dy * dy, "dxdy": dx * dy}
        for c in range(3):
            summed |= {f"px{c}": px[:, c], f"px2{c}": px[:, c] ** 2, f"loc{c}": loc[:, c],
                       f"hsv{c}": hsv[:, c].astype(np.float64)}
        summed |= {"ll": ll, "ll2": ll * ll, "locl": take(local_lb)[:, 0], "lap": take(lapb)[:, 0],
                   "n_llr1": (ll >= 1.0).astype(np.float64), "n_llr2": (ll >= 2.0).astype(np.float64)}
        S = dict(zip(SUMS, region_sums_numpy(lab, np.stack([summed[q] for q in SUMS]), k)))

    mxx, myy, mxy = S["dx2"] / a, S["dy2"] / a, S["dxdy"] / a
    tr, det = mxx + myy, mxx * myy - mxy * mxy
    disc = np.sqrt(np.maximum(tr * tr / 4 - det, 0.0))
    l1 = tr / 2 + disc
    l2 = np.maximum(tr / 2 - disc, 1e-3)
    f = [np.log(a), bw / bh, a / (bw * bh), 0.5 * np.log(np.maximum(l1, 1e-3) / l2), np.log(np.maximum(l1, 1e-3))]
    mus = []
    for c in range(3):
        mu = S[f"px{c}"] / a
        sd = np.sqrt(np.maximum(S[f"px2{c}"] / a - mu * mu, 0.0))
        mus.append(mu)
        f += [mu / 255, sd / 255, (mu - frame_mean[c]) / 255, (mu - S[f"loc{c}"] / a) / 255]
    f.append((2 * mus[1] - mus[0] - mus[2]) / 255)
    ml = S["ll"] / a
    f += [ml, np.sqrt(np.maximum(S["ll2"] / a - ml * ml, 0.0)), ml - S["locl"] / a]
    ml = S["lap"] / a
    f += [ml / 32, ml / lap_ref]
    f += [S[f"hsv{c}"] / a / 255 for c in range(3)]
    n1, n2 = S["n_llr1"], S["n_llr2"]
    f += [n1 / a, n2 / a, np.log1p(n1), np.log1p(n2)]
    return np.stack(f, 1)


def region_sums_numpy(lab: np.ndarray, rows: np.ndarray, k: int) -> np.ndarray:
    """``(m, k)``: for each of the ``m`` rows of per-pixel quantities, its
    sum over the pixels of each region 1..k (``lab``: each pixel's region),
    with ``np.bincount``, which adds in pixel order (the path without numba;
    the compiled :func:`~teapluck.vision._kernel.feature_sums` adds in the
    same order)."""
    return np.stack([np.bincount(lab, weights=r, minlength=k + 1)[1:] for r in rows])


class TreeEnsemble:
    """Sum of regression trees (+ baseline) -> logistic probability.

    Arrays (one row per node, trees concatenated; child indices global):
    ``feature`` (int, -1 for a leaf), ``threshold`` (go left when x <=
    threshold), ``left``, ``right``, ``value``; ``roots`` the first node of
    each tree; ``baseline`` the raw-score offset."""

    def __init__(self, feature: np.ndarray, threshold: np.ndarray, left: np.ndarray, right: np.ndarray,
                 value: np.ndarray, roots: np.ndarray, baseline: float) -> None:
        self.feature = np.asarray(feature, np.int64)
        self.threshold = np.asarray(threshold, np.float64)
        self.left = np.asarray(left, np.int64)
        self.right = np.asarray(right, np.int64)
        self.value = np.asarray(value, np.float64)
        self.roots = np.asarray(roots, np.int64)
        self.baseline = float(baseline)
        leaf = self.feature < 0
        # leaves point to themselves so the descent can run a fixed number of steps
        self.left = np.where(leaf, np.arange(len(leaf)), self.left)
        self.right = np.where(leaf, np.arange(len(leaf)), self.right)
        self._feat = np.where(leaf, 0, self.feature)
        self._thr = np.where(leaf, np.inf, self.threshold)
        self.depth = self._max_depth()
        self._child = np.stack([self.left, self.right], 1).ravel()

    def _max_depth(self) -> int:
        """Longest root-to-leaf path (parents are stored before children)."""
        depth = np.zeros(len(self.feature), np.int64)
        for i in np.flatnonzero(self.feature >= 0).tolist():
            depth[self.left[i]] = depth[self.right[i]] = depth[i] + 1
        return int(depth.max()) if len(depth) else 0

    @classmethod
    def from_sklearn(cls, model) -> "TreeEnsemble":  # noqa: ANN001 - sklearn is optional
        feats, thrs, lefts, rights, vals, roots = [], [], [], [], [], []
        base = 0
        for (pred,) in model._predictors:
            nd = pred.nodes
            roots.append(base)
            leaf = nd["is_leaf"].astype(bool)
            feats.append(np.where(leaf, -1, nd["feature_idx"]))
            thrs.append(nd["num_threshold"])
            lefts.append(nd["left"].astype(np.int64) + base)
            rights.append(nd["right"].astype(np.int64) + base)
            vals.append(nd["value"])
            base += len(nd)
        return cls(np.concatenate(feats), np.concatenate(thrs), np.concatenate(lefts), np.concatenate(rights),
                   np.concatenate(vals), np.array(roots), float(np.ravel(model._baseline_prediction)[0]))

    @classmethod
    def mean_of(cls, members: Sequence["TreeEnsemble"]) -> "TreeEnsemble":
        """One ensemble whose raw score is the mean of the ``members``' raw
        scores (their logits averaged): all their trees, each leaf value
        divided by the number of members. One model file, one descent."""
        if not members:
            raise ValueError("TreeEnsemble.mean_of: no members")
        k, base, parts = len(members), 0, []
        for m in members:
            parts.append((m.feature, m.threshold, m.left + base, m.right + base, m.value / k, m.roots + base))
            base += len(m.feature)
        cols = [np.concatenate(c) for c in zip(*parts)]
        return cls(*cols, float(np.mean([m.baseline for m in members])))

    def arrays(self) -> dict[str, np.ndarray]:
        return {"t_feature": self.feature, "t_threshold": self.threshold, "t_left": self.left,
                "t_right": self.right, "t_value": self.value, "t_roots": self.roots,
                "t_baseline": np.array([self.baseline])}

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> "TreeEnsemble":
        return cls(a["t_feature"], a["t_threshold"], a["t_left"], a["t_right"], a["t_value"], a["t_roots"],
                   float(a["t_baseline"][0]))

    def raw(self, X: np.ndarray) -> np.ndarray:
        n = len(X)
        if n == 0:
            return np.zeros(0)
        node = self.leaves(X)
        return self.value[node].sum(1) + self.baseline

    def leaves(self, X: np.ndarray) -> np.ndarray:
        """The leaf each row reaches in each tree, ``(rows, trees)``: with the
        compiled descent when numba is there (~3x quicker for a frame's
        ~180 candidates: 0.45 ms against 1.3), else with numpy, all rows and
        trees at once."""
        X = np.ascontiguousarray(X, np.float64)
        kernels = compiled_kernels()
        if kernels is None:
            return self.leaves_numpy(X)
        node = np.empty((len(X), len(self.roots)), np.int64)
        kernels.tree_leaves(X, self.roots, self._feat, self._thr, self._child, self.depth, node)
        return node

    def leaves_numpy(self, X: np.ndarray) -> np.ndarray:
        """:meth:`leaves` with numpy alone (the path without numba)."""
        n = len(X)
        Xf = np.ascontiguousarray(X, np.float64).ravel()
        base = (np.arange(n, dtype=np.int64) * X.shape[1])[:, None]
        node = np.broadcast_to(self.roots, (n, len(self.roots))).copy()
        for _ in range(self.depth):
            # right when not (x <= threshold): NaN goes right, as in the sklearn trees' default
            right = ~(Xf[base + self._feat[node]] <= self._thr[node])
            node = self._child[2 * node + right]
        return node

    def proba(self, X: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-np.clip(self.raw(X), -30, 30)))
