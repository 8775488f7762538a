"""Segmentation models behind one interface, and their file format.

* :class:`LinearModel` -- the paper's rule (Eq. 1/4), full resolution, exact.
* :class:`ColourRegionModel` -- the stronger model: the frame shrunk by 6
  and colour-normalised per frame (channel medians -> 100), a quantised-colour
  likelihood table (32 levels per channel, log-likelihood ratio of tender vs
  background, ``cv2.calcBackProject``) proposes regions; a boosted-tree
  region classifier on vectorised shape, colour, surround-contrast and
  texture features (:mod:`.regionfeat`, evaluated in numpy) accepts them and
  gives the probability used as the target's confidence.

Model file format (``.npz``, written by ``teapluck-vision fit``): key ``meta``
is a JSON string ``{"format": "teapluck-vision-model", "version": 1,
"kind": "linear" | "colour-region", ...}``; a linear model (version 1) stores
x, y, z, t in ``meta``; a colour-region model (version 5) adds arrays
``table`` (32x32x32 float32 natural-log LLR in 1/256 steps, B,G,R order) and
the tree arrays of :meth:`TreeEnsemble.arrays`, with ``pixel_llr``,
``region_thr``, ``scale``, ``blur``, ``split_levels``, ``norm``,
``norm_level``, ``min_px``, ``features`` in ``meta``. Version 2 (uint8
table), 3 (full resolution, no colour normalisation) and 4 (26 features,
without the strong-pixel counts) files are refused with a message saying to
refit.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import cv2
import numpy as np

from teapluck.vision.detect import (
    Region,
    build_regions,
    clean_mask,
    components,
    find_targets,
    full_labels,
    kept,
    regions,
    shape_confidence,
    sort_targets,
    to_target,
)
from teapluck.vision.regionfeat import FEATURES, TreeEnsemble, region_features
from teapluck.vision.segment import LinearColorRule, check_frame
from teapluck.vocab.errors import VisionModelError
from teapluck.vocab.targets import Target

if TYPE_CHECKING:
    from teapluck.vision.learned.model import LearnedModel

FORMAT = "teapluck-vision-model"
BINS = 32
COLOUR_REGION_VERSION = 5


class ModelFileError(VisionModelError, ValueError):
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


LLR_STEP = 256  # the table is stored in 1/256 LLR steps (|LLR| < 128): a float map in effect
SPLIT_LEVELS = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
NORMS = ("none", "median")
NORM_LEVEL = 100.0  # per-channel median of a normalised frame


def quantise_table(llr: np.ndarray) -> np.ndarray:
    """float32 LLR table rounded to the lookup's 1/256 steps (what inference sees)."""
    code = np.clip(np.round(np.asarray(llr, np.float64) * LLR_STEP), -32768, 32767)
    return (code / LLR_STEP).astype(np.float32)


def channel_medians(bgr: np.ndarray) -> np.ndarray:
    """Per-channel median (lower median, exact integers) from 256-bin histograms."""
    n = bgr.shape[0] * bgr.shape[1]
    out = np.zeros(3)
    for c in range(3):
        cdf = np.cumsum(cv2.calcHist([bgr], [c], None, [256], [0, 256]).ravel())
        out[c] = float(np.searchsorted(cdf, (n + 1) // 2))
    return out


def normalise_colours(bgr: np.ndarray, how: str = "median") -> np.ndarray:
    """Per-frame colour normalisation: ``median`` scales each channel so its
    median (over the frame: mostly foliage) becomes :data:`NORM_LEVEL` --
    von Kries white balance and exposure in one, so the colour table sees
    cameras alike; ``none`` leaves the frame as it is."""
    if how == "none":
        return bgr
    if how != "median":
        raise ValueError(f"colour normalisation must be one of {NORMS}, got {how!r}")
    g = NORM_LEVEL / np.maximum(channel_medians(bgr), 1.0)
    lut = np.clip(np.round(np.arange(256)[:, None] * g[None, :]), 0, 255).astype(np.uint8)
    return cv2.LUT(bgr, lut.reshape(256, 1, 3))


@dataclass
class ColourRegionModel:
    """Colour-normalised LLR table -> candidate regions -> tree-ensemble region classifier.

    Working frame: the frame shrunk by ``scale`` (``cv2.INTER_LINEAR``; an
    exact factor of 4 averages 2x2 pixels of each 4x4 block), then
    colour-normalised per frame (``norm``, :func:`normalise_colours`).
    Pixels: ``table`` (32x32x32 float32 natural-log LLR tender/background,
    B,G,R index order, in 1/256 steps) looked up with two
    ``cv2.calcBackProject`` passes (high and low byte of the 16-bit code)
    into a float32 map; the map is box-smoothed (``blur`` px) and pixels with
    smoothed LLR >= ``pixel_llr`` are candidates.
    Regions: opening (``open_px // scale``), fast components; a component
    larger than ``max_area`` (typically a whole sunlit patch of canopy joined
    through leaf-coloured background) is re-thresholded inside at the next of
    ``split_levels`` (smoothed LLR) until it falls apart or the levels run
    out; then the area limits (divided by ``scale``^2, and at least
    ``min_px`` working pixels: smaller specks are noise at this scale), the vectorised
    features of :mod:`.regionfeat` (taken from the *unsmoothed* LLR map) and
    a boosted-tree ensemble (numpy evaluation) giving the probability; kept
    when >= ``region_thr``. Boxes, areas, centroids map back to frame
    pixels; the label image is the working one enlarged (nearest)."""

    table: np.ndarray
    trees: TreeEnsemble
    pixel_llr: float = 0.0
    region_thr: float = 0.5
    scale: int = 6
    blur: int = 1
    split_levels: tuple[float, ...] = SPLIT_LEVELS
    norm: str = "median"
    min_px: int = 3
    kind: str = "colour-region"

    def __post_init__(self) -> None:
        self.table = quantise_table(self.table)
        code = (np.round(self.table.astype(np.float64) * LLR_STEP) + 32768).astype(np.int64)
        self._hi = cv2.Mat(np.ascontiguousarray(code >> 8, np.float32), wrap_channels=False)
        self._lo = cv2.Mat(np.ascontiguousarray(code & 255, np.float32), wrap_channels=False)
        self.split_levels = tuple(float(v) for v in self.split_levels)
        if self.norm not in NORMS:
            raise ValueError(f"colour normalisation must be one of {NORMS}, got {self.norm!r}")
        if self.scale < 1:
            raise ValueError(f"scale must be >= 1, got {self.scale}")

    def downscale(self, bgr: np.ndarray) -> np.ndarray:
        """The working frame: shrunk by ``scale`` and colour-normalised."""
        if self.scale != 1:
            h, w = bgr.shape[:2]
            bgr = cv2.resize(bgr, (max(1, w // self.scale), max(1, h // self.scale)),
                             interpolation=cv2.INTER_LINEAR)
        return normalise_colours(bgr, self.norm)

    def llr_raw(self, small: np.ndarray) -> np.ndarray:
        """Per-pixel float32 LLR (equal to ``table`` at each pixel's colour)."""
        rng = [0, 256, 0, 256, 0, 256]
        hi = cv2.calcBackProject([small], [0, 1, 2], self._hi, rng, 1)
        lo = cv2.calcBackProject([small], [0, 1, 2], self._lo, rng, 1)
        return cv2.addWeighted(hi, 1.0, lo, 1.0 / LLR_STEP, -32768.0 / LLR_STEP, dtype=cv2.CV_32F)

    def smooth(self, raw: np.ndarray) -> np.ndarray:
        return cv2.blur(raw, (self.blur, self.blur)) if self.blur > 1 else raw

    def llr_map(self, small: np.ndarray) -> np.ndarray:
        """Smoothed float32 LLR map (what is thresholded)."""
        return self.smooth(self.llr_raw(small))

    def _binary(self, sm: np.ndarray, level: float) -> np.ndarray:
        # sm >= level as 0/1 (THRESH_BINARY is '>'; nextafter makes it '>=')
        _, m = cv2.threshold(sm, float(np.nextafter(np.float32(level), np.float32(-np.inf))), 1, cv2.THRESH_BINARY)
        return m.astype(np.uint8)

    def mask(self, bgr: np.ndarray) -> np.ndarray:
        """Pixel mask (0/255) of the colour table, at frame size."""
        check_frame(bgr)
        m = self._binary(self.llr_map(self.downscale(bgr)), self.pixel_llr) * np.uint8(255)
        if self.scale != 1:
            m = cv2.resize(m, (bgr.shape[1], bgr.shape[0]), interpolation=cv2.INTER_NEAREST)
        return m

    def candidates(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int = 3):
        """(working frame, raw llr, kept-label crop, crop offset, kept stats, kept centroids, features),
        all at the working scale; ``min_area``/``max_area``/``open_px`` are in frame pixels."""
        small = self.downscale(bgr)
        raw = self.llr_raw(small)
        sm = self.smooth(raw)
        s2 = self.scale * self.scale
        lo_a, hi_a = max(1, self.min_px, min_area // s2), max(1, max_area // s2)
        opx = max(1, open_px // self.scale)
        m = clean_mask(self._binary(sm, self.pixel_llr), opx)
        lab, off, stats, cents = components(m)
        for level in self.split_levels:
            big = np.flatnonzero(stats[1:, 4] > hi_a) + 1
            if not len(big):
                break
            sel = np.zeros(len(stats), bool)
            sel[big] = True
            x0, y0 = off
            h, w = lab.shape
            weak = sel[lab] & (sm[y0:y0 + h, x0:x0 + w] < level)  # inside the nonzero crop only
            m[y0:y0 + h, x0:x0 + w][weak] = 0
            m = clean_mask(m, opx)
            lab, off, stats, cents = components(m)
        idx = kept(stats, lo_a, hi_a)
        lut = np.zeros(len(stats), np.int32)
        lut[idx] = np.arange(1, len(idx) + 1, dtype=np.int32)
        klab = lut[lab] if lab.size else lab.astype(np.int32)
        st, ce = stats[idx], cents[idx]
        feats = region_features(small, raw, klab, off, st, ce)
        return small, raw, klab, off, st, ce, feats

    def _accepted(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int, shape: bool):
        """(working frame, accepted-label crop, offset, regions in frame pixels, probabilities);
        without ``shape`` (the ``below`` picking point) no label crop is made: ``None``."""
        check_frame(bgr)
        small, _, klab, off, st, ce, feats = self.candidates(bgr, min_area, max_area, open_px)
        p = self.trees.proba(feats)
        acc = np.flatnonzero(p >= self.region_thr)
        lut = np.zeros(len(st) + 1, np.int32)
        lut[acc + 1] = np.arange(1, len(acc) + 1, dtype=np.int32)
        stats = np.vstack([np.zeros((1, 5), np.int32), st[acc]]) if len(st) else np.zeros((1, 5), np.int32)
        cents = np.vstack([np.zeros((1, 2)), ce[acc]]) if len(st) else np.zeros((1, 2))
        crop = None  # build_regions reads labels only for the shape
        if shape:
            crop = klab if not len(st) else (lut[klab] if klab.size else klab)
        regs = build_regions(klab if crop is None else crop, off, stats, cents, np.arange(1, len(acc) + 1), shape=shape)
        s = self.scale
        if s != 1:
            regs = [Region(r.label, tuple(v * s for v in r.box), r.area * s * s,  # type: ignore[arg-type]
                           ((r.centroid[0] + 0.5) * s - 0.5, (r.centroid[1] + 0.5) * s - 0.5),
                           r.axis, r.elongation, r.length * s,
                           ((r.bottom[0] + 0.5) * s - 0.5, (r.bottom[1] + 0.5) * s - 0.5), r.fill,
                           (r.lowest + 1) * s - 1) for r in regs]
        return small, crop, off, regs, [float(v) for v in p[acc]]

    def detect(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int = 3
               ) -> tuple[np.ndarray, np.ndarray, list[Region], list[float]]:
        """Accepted regions with probabilities, mapped back to frame pixels (and the label image)."""
        small, crop, off, regs, conf = self._accepted(bgr, min_area, max_area, open_px, True)
        h, w = bgr.shape[:2]
        lab = full_labels(crop, off, small.shape[:2])
        if self.scale != 1:
            lab = cv2.resize(lab, (w, h), interpolation=cv2.INTER_NEAREST)
        m = ((lab > 0).astype(np.uint8)) * 255
        return m, lab, regs, conf

    def targets(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int = 3,
                pick: str = "below") -> tuple[Target, ...]:
        """The runtime's path: the same targets as :meth:`detect`, without the frame-sized label image."""
        _, _, _, regs, conf = self._accepted(bgr, min_area, max_area, open_px, pick != "below")
        return sort_targets([to_target(r, c, pick=pick) for r, c in zip(regs, conf)])

    def meta(self) -> dict[str, Any]:
        return {"kind": self.kind, "pixel_llr": float(self.pixel_llr), "region_thr": float(self.region_thr),
                "scale": int(self.scale), "blur": int(self.blur), "split_levels": list(self.split_levels),
                "norm": self.norm, "norm_level": NORM_LEVEL, "min_px": int(self.min_px), "features": list(FEATURES)}


def save_model(model: LinearModel | ColourRegionModel, path: Path | str, extra: dict[str, Any] | None = None) -> None:
    meta = {"format": FORMAT, "version": 1, **model.meta(), **(extra or {})}
    arrays: dict[str, np.ndarray] = {}
    if isinstance(model, ColourRegionModel):
        meta["version"] = COLOUR_REGION_VERSION
        arrays = {"table": model.table.astype(np.float32), **model.trees.arrays()}
    with open(path, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)


def load_model(path: Path | str) -> "LinearModel | ColourRegionModel | LearnedModel":
    """Read a model file, or :class:`ModelFileError` naming it and the problem.
    An ``.onnx`` file is a learned shoot-instance model (:mod:`.learned.model`)."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    if path.suffix.lower() == ".onnx":
        from teapluck.vision.learned.model import LearnedModel
        return LearnedModel.from_file(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in z.files if k != "meta"}
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
        raise ModelFileError(f"{path}: not a teapluck-vision model file ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(f"{path}: not a teapluck-vision model file (missing format tag)")
    if meta.get("kind") == "colour-region" and meta.get("version") in (1, 2, 3, 4):
        what = {1: "uint8 LLR table", 2: "uint8 LLR table", 3: "full-resolution, no colour normalisation",
                4: "no strong-pixel features"}[meta["version"]]
        raise ModelFileError(f"{path}: colour-region model version {meta.get('version')} ({what}, "
                             f"{len(meta.get('features', [])) or 'old'} features) is no longer supported; refit it "
                             f"with 'teapluck-vision fit DATASET --kind colour-region' (version {COLOUR_REGION_VERSION})")
    if meta.get("version") not in (1, COLOUR_REGION_VERSION) or (
            meta.get("kind") == "colour-region" and meta.get("version") != COLOUR_REGION_VERSION):
        raise ModelFileError(f"{path}: unsupported model version {meta.get('version')!r}")
    kind = meta.get("kind")
    try:
        if kind == "linear":
            return LinearModel(LinearColorRule(float(meta["x"]), float(meta["y"]), float(meta["z"]), float(meta["t"])))
        if kind == "colour-region":
            tbl = arrays["table"]
            if tbl.shape != (BINS, BINS, BINS):
                raise ModelFileError(f"{path}: colour table has shape {tbl.shape}, expected 32x32x32")
            if meta.get("features") not in (None, list(FEATURES)):
                raise ModelFileError(f"{path}: model features {meta['features']} differ from this version's "
                                     f"{list(FEATURES)}; refit it")
            return ColourRegionModel(tbl.astype(np.float32), TreeEnsemble.from_arrays(arrays),
                                     float(meta["pixel_llr"]), float(meta["region_thr"]), int(meta["scale"]),
                                     int(meta["blur"]), tuple(meta["split_levels"]), str(meta["norm"]), int(meta["min_px"]))
    except KeyError as e:
        raise ModelFileError(f"{path}: model file lacks {e}") from None
    raise ModelFileError(f"{path}: unknown model kind {kind!r}")
