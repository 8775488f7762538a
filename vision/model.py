"""Segmentation models behind one interface, and their file format.

* :class:`LinearModel` -- the paper's rule (Eq. 1/4), full resolution, exact.
* :class:`ColourRegionModel` -- the stronger model: a quantised-colour
  likelihood table (32 levels per channel, log-likelihood ratio of tender vs
  background, ``cv2.calcBackProject``), box-smoothed, proposes regions; a
  boosted-tree region classifier on vectorised shape, colour and texture
  features (:mod:`.regionfeat`, evaluated in numpy) accepts them and gives
  the probability used as the target's confidence.

Model file format (``.npz``, written by ``teapluck-vision fit``): key ``meta``
is a JSON string ``{"format": "teapluck-vision-model", "version": 1,
"kind": "linear" | "colour-region", ...}``; a linear model (version 1) stores
x, y, z, t in ``meta``; a colour-region model (version 2) adds arrays
``table`` (32x32x32 uint8, 128 + 16*LLR, B,G,R order) and the tree arrays of
:meth:`TreeEnsemble.arrays`, with ``pixel_thr``, ``region_thr``, ``scale``,
``blur`` in ``meta``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from teapluck.vision.detect import (Region, build_regions, clean_mask, components, find_targets, full_labels, kept,
                                    regions, shape_confidence)
from teapluck.vision.regionfeat import FEATURES, TreeEnsemble, region_features
from teapluck.vision.segment import LinearColorRule, check_frame
from teapluck.vision.targets import Target

FORMAT = "teapluck-vision-model"
BINS = 32


class ModelFileError(ValueError):
    """A model file is missing or not in the teapluck-vision format."""


class Model(Protocol):
    kind: str

    def mask(self, bgr: np.ndarray) -> np.ndarray: ...

    def detect(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int
               ) -> tuple[np.ndarray, np.ndarray, list[Region], list[float]]: ...


@dataclass
class LinearModel:
    rule: LinearColorRule = field(default_factory=LinearColorRule)
    kind: str = "linear"

    def mask(self, bgr: np.ndarray) -> np.ndarray:
        return self.rule.mask(bgr)

    def detect(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int = 3
               ) -> tuple[np.ndarray, np.ndarray, list[Region], list[float]]:
        """(mask 0/255, label image, kept regions, confidences) at full resolution."""
        m = self.mask(bgr)
        labels, regs = regions(clean_mask(m, open_px), min_area, max_area)
        return m, labels, regs, [shape_confidence(r, min_area) for r in regs]

    def targets(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int = 3,
                pick: str = "below") -> tuple[Target, ...]:
        """The runtime's path: mask -> :func:`find_targets` (no label image)."""
        return find_targets(self.mask(bgr), min_area, max_area, open_px, pick=pick)

    def meta(self) -> dict[str, Any]:
        r = self.rule
        return {"kind": "linear", "x": r.x, "y": r.y, "z": r.z, "t": r.t}


@dataclass
class ColourRegionModel:
    """Colour LLR table -> candidate regions -> tree-ensemble region classifier.

    Pixels: ``table`` (32x32x32 uint8, 128 + 16*LLR, B,G,R index order),
    looked up with ``cv2.calcBackProject`` at 1/``scale`` resolution,
    optionally box-smoothed (``blur`` px), kept where >= ``pixel_thr``.
    Regions: opening, fast components, area limits, then the vectorised
    features of :mod:`.regionfeat` and a boosted-tree ensemble (numpy
    evaluation) giving the probability; kept when >= ``region_thr``."""

    table: np.ndarray
    trees: TreeEnsemble
    pixel_thr: int = 144
    region_thr: float = 0.5
    scale: int = 1
    blur: int = 1
    kind: str = "colour-region"

    def __post_init__(self) -> None:
        self._hist = cv2.Mat(np.ascontiguousarray(self.table, np.float32), wrap_channels=False)

    def downscale(self, bgr: np.ndarray) -> np.ndarray:
        if self.scale == 1:
            return bgr
        h, w = bgr.shape[:2]
        return cv2.resize(bgr, (max(1, w // self.scale), max(1, h // self.scale)), interpolation=cv2.INTER_AREA)

    def llr_map(self, small: np.ndarray) -> np.ndarray:
        llr = cv2.calcBackProject([small], [0, 1, 2], self._hist, [0, 256, 0, 256, 0, 256], 1)
        return cv2.blur(llr, (self.blur, self.blur)) if self.blur > 1 else llr

    def mask(self, bgr: np.ndarray) -> np.ndarray:
        """Pixel mask (0/255) of the colour table, at frame size."""
        check_frame(bgr)
        _, m = cv2.threshold(self.llr_map(self.downscale(bgr)), self.pixel_thr - 1, 255, cv2.THRESH_BINARY)
        if self.scale != 1:
            m = cv2.resize(m, (bgr.shape[1], bgr.shape[0]), interpolation=cv2.INTER_NEAREST)
        return m

    def candidates(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int = 3):
        """(small, llr, kept-label crop, crop offset, kept stats, kept centroids, features)."""
        small = self.downscale(bgr)
        llr = self.llr_map(small)
        _, m = cv2.threshold(llr, self.pixel_thr - 1, 1, cv2.THRESH_BINARY)
        s2 = self.scale * self.scale
        lab, off, stats, cents = components(clean_mask(m, max(1, open_px)))
        idx = kept(stats, max(1, min_area // s2), max(1, max_area // s2))
        lut = np.zeros(len(stats), np.int32)
        lut[idx] = np.arange(1, len(idx) + 1, dtype=np.int32)
        klab = lut[lab] if lab.size else lab.astype(np.int32)
        st, ce = stats[idx], cents[idx]
        fm = np.array(cv2.mean(small)[:3])
        feats = region_features(small, llr, klab, off, st, ce, fm)
        return small, llr, klab, off, st, ce, feats

    def detect(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int = 3
               ) -> tuple[np.ndarray, np.ndarray, list[Region], list[float]]:
        """Accepted regions with probabilities, mapped back to frame pixels."""
        check_frame(bgr)
        small, llr, klab, off, st, ce, feats = self.candidates(bgr, min_area, max_area, open_px)
        p = self.trees.proba(feats)
        acc = np.flatnonzero(p >= self.region_thr)
        lut = np.zeros(len(st) + 1, np.int32)
        lut[acc + 1] = np.arange(1, len(acc) + 1, dtype=np.int32)
        h, w = bgr.shape[:2]
        lab_small = full_labels(klab, off, small.shape[:2], lut if len(st) else None)
        stats = np.vstack([np.zeros((1, 5), np.int32), st[acc]]) if len(st) else np.zeros((1, 5), np.int32)
        cents = np.vstack([np.zeros((1, 2)), ce[acc]]) if len(st) else np.zeros((1, 2))
        crop = klab if not len(st) else (lut[klab] if klab.size else klab)
        regs = build_regions(crop, off, stats, cents, np.arange(1, len(acc) + 1), shape=True)
        s = self.scale
        if s != 1:
            regs = [Region(r.label, tuple(v * s for v in r.box), r.area * s * s,  # type: ignore[arg-type]
                           ((r.centroid[0] + 0.5) * s - 0.5, (r.centroid[1] + 0.5) * s - 0.5),
                           r.axis, r.elongation, r.length * s,
                           ((r.bottom[0] + 0.5) * s - 0.5, (r.bottom[1] + 0.5) * s - 0.5), r.fill,
                           (r.lowest + 1) * s - 1) for r in regs]
            lab = cv2.resize(lab_small, (w, h), interpolation=cv2.INTER_NEAREST)
        else:
            lab = lab_small
        m = ((lab > 0).astype(np.uint8)) * 255
        return m, lab, regs, [float(v) for v in p[acc]]

    def meta(self) -> dict[str, Any]:
        return {"kind": self.kind, "pixel_thr": int(self.pixel_thr), "region_thr": float(self.region_thr),
                "scale": int(self.scale), "blur": int(self.blur), "features": list(FEATURES)}


def save_model(model: LinearModel | ColourRegionModel, path: Path | str, extra: dict[str, Any] | None = None) -> None:
    meta = {"format": FORMAT, "version": 1, **model.meta(), **(extra or {})}
    arrays: dict[str, np.ndarray] = {}
    if isinstance(model, ColourRegionModel):
        meta["version"] = 2
        arrays = {"table": model.table.astype(np.uint8), **model.trees.arrays()}
    with open(path, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)


def load_model(path: Path | str) -> LinearModel | ColourRegionModel:
    """Read a model file, or :class:`ModelFileError` naming it and the problem."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in z.files if k != "meta"}
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
        raise ModelFileError(f"{path}: not a teapluck-vision model file ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(f"{path}: not a teapluck-vision model file (missing format tag)")
    if meta.get("version") not in (1, 2) or (meta.get("kind") == "colour-region" and meta.get("version") != 2):
        raise ModelFileError(f"{path}: unsupported model version {meta.get('version')!r}")
    kind = meta.get("kind")
    try:
        if kind == "linear":
            return LinearModel(LinearColorRule(float(meta["x"]), float(meta["y"]), float(meta["z"]), float(meta["t"])))
        if kind == "colour-region":
            tbl = arrays["table"]
            if tbl.shape != (BINS, BINS, BINS):
                raise ModelFileError(f"{path}: colour table has shape {tbl.shape}, expected 32x32x32")
            return ColourRegionModel(tbl, TreeEnsemble.from_arrays(arrays), int(meta["pixel_thr"]),
                                     float(meta["region_thr"]), int(meta["scale"]), int(meta.get("blur", 1)))
    except KeyError as e:
        raise ModelFileError(f"{path}: model file lacks {e}") from None
    raise ModelFileError(f"{path}: unknown model kind {kind!r}")
