"""Fitting the stronger model (:class:`~.model.ColourRegionModel`) from
labelled tiles.

1. Colour table: tender and background histograms (32 levels per channel)
   over the training images at the model's working scale, Laplace-smoothed;
   the table stores log(p_tender / p_background) as float32 (1/256 steps).
   Pixels whose 5x5-smoothed LLR is >= 0 are candidates; over-large
   components are split by re-thresholding (see :class:`~.model.ColourRegionModel`).
2. Region classifier: candidate regions of the training images, labelled
   positive when they overlap a labelled shoot (the evaluation's overlap
   rule); features per :data:`~.regionfeat.FEATURES`; scikit-learn's
   ``HistGradientBoostingClassifier`` exported to numpy arrays.
3. The region threshold is chosen on *out-of-fold* probabilities (grouped by
   camera inside the training set when it has several cameras): the highest
   R_i with R_m <= ``max_rm`` -- never on an evaluation split.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import cv2
import numpy as np

from teapluck.vision.dataset import Item, instance_masks, read_image
from teapluck.vision.detect import full_labels
from teapluck.vision.model import BINS, ColourRegionModel
from teapluck.vision.regionfeat import TreeEnsemble

Progress = Callable[[str], None]


def _quant_index(bgr: np.ndarray) -> np.ndarray:
    q = (bgr >> 3).astype(np.int32)
    return (q[..., 0] * BINS + q[..., 1]) * BINS + q[..., 2]


def logistic_fit(X: np.ndarray, y: np.ndarray, lam: float = 1e-2, iters: int = 50
                 ) -> tuple[np.ndarray, float]:
    """Weights and bias of L2-regularised logistic regression (X standardised)."""
    n, d = X.shape
    A = np.hstack([X, np.ones((n, 1))])
    w = np.zeros(d + 1)
    reg = lam * n * np.eye(d + 1)
    reg[-1, -1] = 0.0
    for _ in range(iters):
        p = 1 / (1 + np.exp(-np.clip(A @ w, -30, 30)))
        g = A.T @ (p - y) + reg @ w
        H = (A * (p * (1 - p))[:, None]).T @ A + reg + 1e-9 * np.eye(d + 1)
        step = np.linalg.solve(H, g)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return w[:-1], float(w[-1])


@dataclass
class _Cand:
    feats: np.ndarray  # n_regions x d
    pos: np.ndarray  # region overlaps a shoot
    cover: list[np.ndarray]  # per shoot: indices of regions overlapping it
    group: str


def _load(items: Sequence[Item], scale: int) -> list[tuple[Item, np.ndarray, list[np.ndarray]]]:
    out = []
    for it in items:
        img = read_image(it.image_path)
        shoots = instance_masks(it, img.shape[:2])
        if scale != 1:
            size = (img.shape[1] // scale, img.shape[0] // scale)
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            shoots = [cv2.resize(s, size, interpolation=cv2.INTER_NEAREST) for s in shoots]
            shoots = [s for s in shoots if s.any()]
        out.append((it, img, shoots))
    return out


def _boosted(X: np.ndarray, y: np.ndarray, seed: int = 0):  # noqa: ANN202 - sklearn is optional
    try:
        from sklearn.ensemble import HistGradientBoostingClassifier
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise RuntimeError("fitting the colour-region model needs scikit-learn (pip install scikit-learn)") from e
    return HistGradientBoostingClassifier(max_iter=200, learning_rate=0.1, max_leaf_nodes=15,
                                          l2_regularization=1.0, random_state=seed).fit(X, y)


def _score(cands: Sequence[_Cand], probs: Sequence[np.ndarray], thr: float) -> tuple[float, float]:
    ident = mis = n = 0
    for c, p in zip(cands, probs):
        acc = p >= thr
        n += len(c.cover)
        ident += sum(1 for cv in c.cover if len(cv) and acc[cv].any())
        mis += int(np.count_nonzero(acc & ~c.pos))
    return ident / max(n, 1), mis / max(n, 1)


def choose_threshold(cands: Sequence[_Cand], probs: Sequence[np.ndarray], max_rm: float = 0.08) -> float:
    """Highest R_i with R_m <= ``max_rm`` on out-of-fold probabilities (else
    the best R_i - R_m)."""
    grid = np.round(np.arange(0.02, 0.99, 0.01), 2)
    res = [(t, *_score(cands, probs, t)) for t in grid]
    ok = [r for r in res if r[2] <= max_rm]
    if ok:
        return float(max(ok, key=lambda r: (r[1], r[0]))[0])
    return float(max(res, key=lambda r: r[1] - r[2])[0])


def fit_colour_region(items: Sequence[Item], min_area: int = 40, max_area: int = 200_000, scale: int = 1,
                      blur: int = 5, pixel_llr: float = 0.0, max_rm: float = 0.08,
                      progress: Progress | None = None) -> ColourRegionModel:
    """Fit the colour table and region classifier on ``items`` (about a
    minute for 130 tiles; needs scikit-learn at fit time only)."""
    if not items:
        raise ValueError("fit_colour_region: no training images")
    data = _load(items, scale)
    ht = np.zeros(BINS ** 3)
    hb = np.zeros(BINS ** 3)
    for _, img, shoots in data:
        gt = np.zeros(img.shape[:2], bool)
        for s in shoots:
            gt |= s > 0
        idx = _quant_index(img)
        ht += np.bincount(idx[gt], minlength=BINS ** 3)
        hb += np.bincount(idx[~gt], minlength=BINS ** 3)
    a = 1.0  # Laplace smoothing
    llr = np.log((ht + a) / (ht.sum() + a * ht.size)) - np.log((hb + a) / (hb.sum() + a * hb.size))
    table = llr.astype(np.float32).reshape(BINS, BINS, BINS)
    if progress:
        progress(f"colour table from {int(ht.sum())} tender / {int(hb.sum())} background pixels")
    proto = ColourRegionModel(table, TreeEnsemble(np.array([-1]), np.zeros(1), np.zeros(1, np.int64),
                                                  np.zeros(1, np.int64), np.zeros(1), np.zeros(1, np.int64), 0.0),
                              pixel_llr, 0.5, 1, blur)
    cands: list[_Cand] = []
    for it, img, shoots in data:
        _, _, klab, off, st, _, feats = proto.candidates(img, max(1, min_area // scale ** 2), max_area // scale ** 2)
        lab = full_labels(klab, off, img.shape[:2])
        pos = np.zeros(len(st), bool)
        cover = []
        for s in shoots:
            ls = np.unique(lab[s > 0])
            ls = ls[ls > 0] - 1
            pos[ls] = True
            cover.append(ls)
        cands.append(_Cand(feats, pos, cover, it.group))
    X = np.vstack([c.feats for c in cands])
    y = np.concatenate([c.pos for c in cands])
    if len(X) == 0 or y.min() == y.max():
        raise ValueError("fit_colour_region: need both shoot and non-shoot candidate regions")
    groups = sorted({c.group for c in cands})
    fold_of = [c.group if len(groups) >= 2 else str(k % 3) for k, c in enumerate(cands)]
    oof = [np.zeros(len(c.feats)) for c in cands]
    for f in sorted(set(fold_of)):
        tr = [k for k in range(len(cands)) if fold_of[k] != f]
        ytr = np.concatenate([cands[k].pos for k in tr])
        if ytr.min() == ytr.max():
            continue
        clf = TreeEnsemble.from_sklearn(_boosted(np.vstack([cands[k].feats for k in tr]), ytr))
        for k in range(len(cands)):
            if fold_of[k] == f:
                oof[k] = clf.proba(cands[k].feats)
    thr = choose_threshold(cands, oof, max_rm)
    trees = TreeEnsemble.from_sklearn(_boosted(X, y))
    if progress:
        ri, rm = _score(cands, oof, thr)
        progress(f"region classifier on {len(X)} regions ({int(y.sum())} shoot), threshold {thr:.2f} "
                 f"(out-of-fold R_i {ri:.3f} R_m {rm:.3f})")
    return ColourRegionModel(table, trees, pixel_llr, thr, scale, blur)
