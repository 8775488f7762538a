"""Fitting the stronger model (:class:`~.model.ColourRegionModel`) from
labelled tiles.

0. Training frames: every tile as taken and resized by each factor in
   :data:`ZOOMS` (a nearer and a farther camera; :func:`_load`). The
   zoomed copies train the table and the classifier; only the tiles as
   taken are scored in the nested folds (3.).
1. Colour table: tender and background histograms (32 levels per channel)
   of the training images' *working frames* (shrunk by ``scale``, colour
   normalised per frame), every camera weighted equally, Laplace-smoothed;
   the table stores log(p_tender / p_background) as float32 (1/256 steps).
   Pixels whose LLR (box-smoothed over ``blur`` px; the default 1 is no
   smoothing) is >= 0 are candidates; over-large
   components are split by re-thresholding (see :class:`~.model.ColourRegionModel`).
2. Region classifier: candidate regions of the training images, labelled
   positive when they overlap a labelled shoot (the evaluation's overlap
   rule), each weighted by the number of shoots it overlaps (at least 1:
   what accepting it is worth to R_i), every camera's regions weighing the
   same in total; features per
   :data:`~.regionfeat.FEATURES`; scikit-learn's
   ``HistGradientBoostingClassifier`` (leaves of >= 100 regions when there
   are >= 5000) exported to numpy arrays -- with three or more cameras, one
   per camera left out, their logits averaged into one tree ensemble
   (:func:`_classifier`).
3. The region threshold is chosen on *out-of-fold* probabilities of nested
   folds (one training camera held out at a time; table, candidates and
   classifier refitted without it): the highest R_i with R_m <= ``max_rm``
   -- never on an evaluation split.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple, Sequence

import cv2
import numpy as np

from teapluck.vision.dataset import Item, instance_masks, read_image
from teapluck.vision.detect import full_labels
from teapluck.vision.model import BINS, ColourRegionModel
from teapluck.vision.regionfeat import TreeEnsemble

Progress = Callable[[str], None]
TREES = 200  # boosting rounds of the region classifier, shared among its members (_classifier)
ZOOMS = (0.7, 1.0, 1.4)  # the training tiles' zoomed copies (fit_colour_region)


def check_zooms(zooms: Sequence[float]) -> tuple[float, ...]:
    """The training zooms as :func:`fit_colour_region` uses them: sorted,
    1 included; ``ValueError`` for a factor outside 0.1..10 (or NaN)."""
    zs = tuple(sorted({1.0, *(float(z) for z in zooms)}))
    if any(not 0.1 <= z <= 10 for z in zs):
        raise ValueError(f"zooms must be between 0.1 and 10, got {', '.join(f'{z:g}' for z in zs)}")
    return zs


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


class _Frame(NamedTuple):
    """One training image at the working scale: ``small`` (shrunk and colour
    normalised), ``frac`` the tender fraction per working pixel, ``shoots``
    one working-scale mask per labelled shoot, ``zoom`` the factor the tile
    was resized by first (1 = as taken; other values are augmented copies)."""
    item: Item
    small: np.ndarray
    frac: np.ndarray
    shoots: list[np.ndarray]
    zoom: float


def _load(items: Sequence[Item], proto: ColourRegionModel, zooms: Sequence[float] = (1.0,)) -> list[_Frame]:
    """The training frames: every item at every zoom in ``zooms``.

    A zoomed copy is the tile (and its shoot masks, nearest neighbour)
    resized by that factor before the working frame is made, i.e. the
    same canopy seen by a camera nearer or farther. A shoot's working mask
    holds every working pixel whose frame block (the nearest-neighbour
    enlargement the label image uses) touches the shoot, so "a candidate
    overlaps a shoot" here is the evaluation's overlap rule."""
    out = []
    for it in items:
        img0 = read_image(it.image_path)
        shoots0 = instance_masks(it, img0.shape[:2])
        for z in zooms:
            if z == 1.0:
                img, shoots = img0, shoots0
            else:
                size = (int(round(img0.shape[1] * z)), int(round(img0.shape[0] * z)))
                img = cv2.resize(img0, size, interpolation=cv2.INTER_AREA if z < 1 else cv2.INTER_LINEAR)
                shoots = [m for s in shoots0 if (m := cv2.resize(s, size, interpolation=cv2.INTER_NEAREST)).any()]
            H, W = img.shape[:2]
            small = proto.downscale(img)
            h, w = small.shape[:2]
            gt = np.zeros((H, W), np.uint8)
            ws = []
            for s in shoots:
                gt |= (s > 0).astype(np.uint8)
                ys, xs = np.nonzero(s)
                m = np.zeros((h, w), np.uint8)
                m[np.minimum(ys * h // H, h - 1), np.minimum(xs * w // W, w - 1)] = 1
                ws.append(m)
            frac = cv2.resize(gt.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) if (h, w) != (H, W) \
                else gt.astype(np.float32)
            out.append(_Frame(it, small, frac, ws, float(z)))
    return out


def colour_table(data: Sequence[_Frame]) -> np.ndarray:
    """LLR table with every camera (group) weighted equally: per-group
    tender and background histograms (working pixels at least half inside a
    shoot are tender) normalised to sum 1, summed, Laplace-smoothed with one
    pixel of an average group."""
    by: dict[str, list[np.ndarray]] = {}
    for it, small, frac, *_ in data:
        idx = _quant_index(small)
        gt = frac >= 0.5
        t = np.bincount(idx[gt], minlength=BINS ** 3).astype(np.float64)
        b = np.bincount(idx[~gt], minlength=BINS ** 3).astype(np.float64)
        acc = by.setdefault(it.group, [np.zeros(BINS ** 3), np.zeros(BINS ** 3)])
        acc[0] += t
        acc[1] += b
    ht, hb = np.zeros(BINS ** 3), np.zeros(BINS ** 3)
    nt, nb = [], []
    for t, b in by.values():
        nt.append(t.sum())
        nb.append(b.sum())
        ht += t / max(t.sum(), 1.0)
        hb += b / max(b.sum(), 1.0)
    at, ab = 1.0 / max(np.mean(nt), 1.0), 1.0 / max(np.mean(nb), 1.0)
    llr = np.log((ht + at) / (ht.sum() + at * ht.size)) - np.log((hb + ab) / (hb.sum() + ab * hb.size))
    return llr.astype(np.float32).reshape(BINS, BINS, BINS)


def _weights(cands: Sequence[_Cand]) -> np.ndarray:
    """Per candidate: the number of shoots it overlaps (at least 1), then
    scaled so that every camera (group) has the same total weight: with
    every camera counting alike the classifier cannot lean on the one most
    shoots come from (the comparison: ``docs/vision.md``)."""
    out = []
    for c in cands:
        cv = [v for v in c.cover if len(v)]
        cnt = np.bincount(np.concatenate(cv), minlength=len(c.pos)) if cv else np.zeros(len(c.pos))
        out.append(np.maximum(cnt, 1).astype(np.float64))
    w = np.concatenate(out) if out else np.zeros(0)
    if not len(w):
        return w
    group = np.concatenate([[c.group] * len(c.pos) for c in cands])
    names = sorted(set(group.tolist()))
    each = w.sum() / len(names)
    scaled = w.copy()
    for g in names:
        sel = group == g
        scaled[sel] = w[sel] * each / w[sel].sum()
    return scaled


def _boosted(X: np.ndarray, y: np.ndarray, seed: int = 0, w: np.ndarray | None = None,  # noqa: ANN202
             max_iter: int = TREES, learning_rate: float = 0.1):
    try:
        from sklearn.ensemble import HistGradientBoostingClassifier
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise RuntimeError("fitting the colour-region model needs scikit-learn (pip install scikit-learn)") from e
    # depth <= 6: the numpy evaluation walks every tree to the deepest leaf, so depth is run time;
    # leaves of n/50 regions, from sklearn's default 20 (below 1000 regions) up to 100 (from 5000):
    # smoother scores on an unseen camera
    return HistGradientBoostingClassifier(max_iter=max_iter, learning_rate=learning_rate, max_leaf_nodes=15,
                                          max_depth=6, l2_regularization=1.0,
                                          min_samples_leaf=min(100, max(20, len(X) // 50)),
                                          random_state=seed).fit(X, y, sample_weight=w)


def _classifier(cands: Sequence[_Cand], weigh: bool) -> TreeEnsemble | None:
    """The region classifier for ``cands``. With three or more cameras: one
    boosted model per camera left out, their logits averaged
    (:meth:`TreeEnsemble.mean_of`) -- each member has not seen one of the
    cameras, so the mean leans less on any one camera's look, which is what
    an unseen camera needs (the comparison: ``docs/vision.md``). Each of the k members has
    ``TREES // k`` trees at k times the learning rate, so the whole has as
    many trees as one model: the same run time. Fewer cameras: one model.
    ``None`` when ``cands`` hold one class only."""
    def fit(cs: Sequence[_Cand], n_trees: int) -> TreeEnsemble | None:
        y = np.concatenate([c.pos for c in cs]) if cs else np.zeros(0, bool)
        if not len(y) or y.min() == y.max():
            return None
        clf = _boosted(np.vstack([c.feats for c in cs]), y, w=_weights(cs) if weigh else None,
                       max_iter=n_trees, learning_rate=0.1 * TREES / n_trees)
        return TreeEnsemble.from_sklearn(clf)

    groups = sorted({c.group for c in cands})
    if len(groups) >= 3:
        n_trees = TREES // len(groups)
        members = [m for g in groups if (m := fit([c for c in cands if c.group != g], n_trees)) is not None]
        if members:
            return TreeEnsemble.mean_of(members)
    return fit(cands, TREES)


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


def _stub() -> TreeEnsemble:
    return TreeEnsemble(np.array([-1]), np.zeros(1), np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1),
                        np.zeros(1, np.int64), 0.0)


def fit_colour_region(items: Sequence[Item], min_area: int = 40, max_area: int = 200_000, scale: int = 6,
                      blur: int = 1, pixel_llr: float = 0.0, max_rm: float = 0.08, norm: str = "median",
                      open_px: int = 3, min_px: int = 3, weigh: bool = True,
                      zooms: Sequence[float] = ZOOMS, progress: Progress | None = None) -> ColourRegionModel:
    """Fit the colour table and region classifier on ``items`` (needs
    scikit-learn at fit time only).
    ``weigh``: weight each training region by the shoots it overlaps, every
    camera's regions scaled to the same total (:func:`_weights`).
    ``zooms``: the tiles are also used resized by these factors (1 is
    always included; ``(1,)`` fits on the tiles as taken only). Cameras
    see the canopy from different distances and sizes are among the
    classifier's features, so copies at other zooms teach it shoots and
    leaves at sizes the training cameras do not show (the comparison:
    ``docs/vision.md``). Only fitting changes: the model and its run time
    are those of a model without.

    The threshold comes from out-of-fold probabilities of *nested* folds
    (one camera of the training set held out at a time when it has several;
    else three interleaved folds) in which the colour table, the candidates
    and the classifier are all refitted without the held-out part -- so the
    out-of-fold scores see an unseen camera the way the final model will."""
    if not items:
        raise ValueError("fit_colour_region: no training images")
    proto = ColourRegionModel(np.zeros((BINS, BINS, BINS), np.float32), _stub(), pixel_llr, 0.5, scale, blur,
                              norm=norm, min_px=min_px)
    zooms = check_zooms(zooms)
    data = _load(items, proto, zooms)
    opx = max(1, open_px // scale)  # what ColourRegionModel.candidates uses at the working scale

    def _cands(d, t):  # noqa: ANN001, ANN202 - candidates of working frames (already shrunk and normalised)
        proto_t = ColourRegionModel(t, _stub(), pixel_llr, 0.5, 1, blur, norm="none", min_px=min_px)
        out = []
        lo_a, hi_a = max(1, min_area // scale ** 2), max(1, max_area // scale ** 2)
        for it, small, _, shoots, _ in d:
            _, _, klab, off, st, _, feats = proto_t.candidates(small, lo_a, hi_a, opx)
            lab = full_labels(klab, off, small.shape[:2])
            pos = np.zeros(len(st), bool)
            cover = []
            for s in shoots:
                ls = np.unique(lab[s > 0])
                ls = ls[ls > 0] - 1
                pos[ls] = True
                cover.append(ls)
            out.append(_Cand(feats, pos, cover, it.group))
        return out

    table = colour_table(data)
    cands_all = _cands(data, table)
    if progress:
        progress(f"colour table from {len(items)} images at zooms {', '.join(f'{z:g}' for z in zooms)} "
                 f"({len({it.group for it in items})} groups, equal weight), "
                 f"{sum(len(c.feats) for c in cands_all)} candidate regions")
    X = np.vstack([c.feats for c in cands_all])
    y = np.concatenate([c.pos for c in cands_all])
    if len(X) == 0 or y.min() == y.max():
        raise ValueError("fit_colour_region: need both shoot and non-shoot candidate regions")
    groups = sorted({it.group for it in items})
    # folds by image, so an image's zoomed copies are always on the same side
    fold_by_item = {id(it): it.group if len(groups) >= 2 else str(k % 3) for k, it in enumerate(items)}
    fold_of = [fold_by_item[id(d.item)] for d in data]
    oof_c: list[_Cand] = []
    oof_p: list[np.ndarray] = []
    for f in sorted(set(fold_of)):
        tr = [d for k, d in enumerate(data) if fold_of[k] != f]
        te = [d for k, d in enumerate(data) if fold_of[k] == f and d.zoom == 1.0]  # scored as taken
        t2 = colour_table(tr)
        ctr, cte = _cands(tr, t2), _cands(te, t2)
        clf = _classifier(ctr, weigh)
        if clf is None:  # this fold's training part has one class only
            continue
        oof_c += cte
        oof_p += [clf.proba(c.feats) for c in cte]
    thr = choose_threshold(oof_c, oof_p, max_rm) if oof_c else 0.5
    trees = _classifier(cands_all, weigh)
    assert trees is not None  # both classes were checked above
    if progress:
        ri, rm = _score(oof_c, oof_p, thr) if oof_c else (float("nan"), float("nan"))
        progress(f"region classifier on {len(X)} regions ({int(y.sum())} shoot), threshold {thr:.2f} "
                 f"(nested out-of-fold R_i {ri:.3f} R_m {rm:.3f})")
    return ColourRegionModel(table, trees, pixel_llr, thr, scale, blur, norm=norm, min_px=min_px)
