"""Fitting the stronger model (:class:`~.model.ColourRegionModel`) from
labelled tiles.

1. Colour table: tender and background histograms (32 levels per channel)
   over the training images at the model's working scale, Laplace-smoothed;
   the table stores 128 + 16*log(p_tender / p_background). Pixels with
   LLR >= 0 are candidates.
2. Region classifier: candidate regions of the training images, labelled
   positive when they overlap a labelled shoot (the evaluation's overlap
   rule); features per :data:`~.model.FEATURES`; L2-regularised logistic
   regression fitted by Newton's method (numpy only).
3. The region threshold is chosen on *out-of-fold* probabilities (grouped by
   camera inside the training set when it has several cameras) to maximise
   identified minus misidentified shoots -- never on an evaluation split.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import cv2
import numpy as np

from teapluck.vision.dataset import Item, instance_masks, read_image
from teapluck.vision.model import BINS, ColourRegionModel, region_features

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
    cover: list[list[int]]  # per shoot: indices of regions overlapping it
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


def fit_colour_region(items: Sequence[Item], min_area: int = 40, max_area: int = 200_000, scale: int = 2,
                      lam: float = 1e-2, progress: Progress | None = None) -> ColourRegionModel:
    """Fit the colour table and region classifier on ``items`` (seconds)."""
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
    a = 1.0
    llr = np.log((ht + a) / (ht.sum() + a * ht.size)) - np.log((hb + a) / (hb.sum() + a * hb.size))
    table = np.clip(np.round(128 + 16 * llr), 0, 255).astype(np.uint8).reshape(BINS, BINS, BINS)
    if progress:
        progress(f"colour table from {int(ht.sum())} tender / {int(hb.sum())} background pixels")
    d = 13
    proto = ColourRegionModel(table, np.zeros(d), np.ones(d), np.zeros(d), 0.0, 128, 0.5, 1)
    cands: list[_Cand] = []
    for it, img, shoots in data:
        small, ll, lap, labels, regs = proto.candidates(img, max(1, min_area // scale ** 2) * 1,
                                                        max_area // scale ** 2)
        feats = np.array([region_features(small, ll, lap, labels, r) for r in regs]).reshape(len(regs), d)
        pos = np.zeros(len(regs), bool)
        index = {r.label: k for k, r in enumerate(regs)}
        cover = []
        for s in shoots:
            ls = [index[int(v)] for v in np.unique(labels[s > 0]) if int(v) in index]
            pos[ls] = True
            cover.append(ls)
        cands.append(_Cand(feats, pos, cover, it.group))
    X = np.vstack([c.feats for c in cands])
    y = np.concatenate([c.pos for c in cands]).astype(np.float64)
    if len(X) == 0 or y.min() == y.max():
        raise ValueError("fit_colour_region: need both shoot and non-shoot candidate regions")
    mean, std = X.mean(0), X.std(0) + 1e-9
    groups = sorted({c.group for c in cands})
    # out-of-fold probabilities for the threshold
    oof = [np.zeros(len(c.feats)) for c in cands]
    folds = groups if len(groups) >= 2 else [str(k % 3) for k in range(3)]
    fold_of = [c.group if len(groups) >= 2 else str(k % 3) for k, c in enumerate(cands)]
    for f in folds:
        tr = [k for k in range(len(cands)) if fold_of[k] != f]
        te = [k for k in range(len(cands)) if fold_of[k] == f]
        Xtr = np.vstack([cands[k].feats for k in tr])
        ytr = np.concatenate([cands[k].pos for k in tr]).astype(np.float64)
        if len(te) == 0 or ytr.min() == ytr.max():
            continue
        w, b = logistic_fit((Xtr - mean) / std, ytr, lam)
        for k in te:
            oof[k] = 1 / (1 + np.exp(-np.clip(((cands[k].feats - mean) / std) @ w + b, -30, 30)))
    best = (-1e9, 0.5)
    for thr in np.arange(0.05, 0.96, 0.01):
        ident = mis = 0
        for c, p in zip(cands, oof):
            acc = p >= thr
            ident += sum(1 for cv in c.cover if any(acc[i] for i in cv))
            mis += int(np.count_nonzero(acc & ~c.pos))
        score = ident - mis
        if score > best[0]:
            best = (score, float(thr))
    w, b = logistic_fit((X - mean) / std, y, lam)
    if progress:
        progress(f"region classifier on {len(X)} regions ({int(y.sum())} shoot), threshold {best[1]:.2f}")
    return ColourRegionModel(table, mean, std, w, b, 128, round(best[1], 2), scale)
