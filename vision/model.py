"""Segmentation models behind one interface, and their file format.

* :class:`LinearModel` -- the paper's rule (Eq. 1/4), full resolution, exact.
* :class:`ColourRegionModel` -- the stronger model: a quantised-colour
  likelihood table (32 levels per channel, log-likelihood ratio of tender vs
  background, looked up with ``cv2.calcBackProject`` at half resolution to
  stay within the frame budget) proposes regions; a logistic region
  classifier on shape, colour and texture features (log area, elongation,
  fill, perimeter ratio, colour means and spreads, mean likelihood, mean
  |Laplacian|) accepts them and gives a calibrated probability, used as the
  target's confidence.

Model file format (``.npz``, written by ``teapluck-vision fit``): key ``meta``
is a JSON string ``{"format": "teapluck-vision-model", "version": 1,
"kind": "linear" | "colour-region", ...}``; a linear model stores x, y, z, t
in ``meta``; a colour-region model adds arrays ``table`` (32x32x32 uint8,
128 + 16*LLR, B,G,R order), ``mean``, ``std``, ``w`` (feature scaling and
weights) and ``b``, with ``pixel_thr``, ``region_thr``, ``scale`` in ``meta``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from teapluck.vision.detect import Region, clean_mask, regions, shape_confidence
from teapluck.vision.segment import LinearColorRule, check_frame

FORMAT = "teapluck-vision-model"
BINS = 32
FEATURES = ("log_area", "elongation", "fill", "perim_ratio", "mean_b", "mean_g", "mean_r",
            "std_b", "std_g", "std_r", "mean_llr", "mean_lap", "exg")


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

    def meta(self) -> dict[str, Any]:
        r = self.rule
        return {"kind": "linear", "x": r.x, "y": r.y, "z": r.z, "t": r.t}


def region_features(bgr: np.ndarray, llr: np.ndarray, lap: np.ndarray, labels: np.ndarray,
                    r: Region) -> np.ndarray:
    x, y, w, h = r.box
    sub = (labels[y:y + h, x:x + w] == r.label).astype(np.uint8)
    roi = bgr[y:y + h, x:x + w]
    mean, std = cv2.meanStdDev(roi, mask=sub)
    ml = cv2.mean(llr[y:y + h, x:x + w], mask=sub)[0]
    mp = cv2.mean(lap[y:y + h, x:x + w], mask=sub)[0]
    cnts, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    perim = sum(cv2.arcLength(c, True) for c in cnts)
    m = mean.ravel()
    exg = (2 * m[1] - m[0] - m[2]) / 255.0
    return np.array([np.log(r.area), min(r.elongation, 10.0), r.fill,
                     perim / (2 * np.sqrt(np.pi * r.area)),
                     *(m / 255.0), *(std.ravel() / 255.0), (ml - 128) / 16.0, mp / 32.0, exg], np.float64)


@dataclass
class ColourRegionModel:
    table: np.ndarray  # 32x32x32 uint8, 128 + 16*LLR
    mean: np.ndarray
    std: np.ndarray
    w: np.ndarray
    b: float
    pixel_thr: int = 128
    region_thr: float = 0.5
    scale: int = 2
    kind: str = "colour-region"

    def __post_init__(self) -> None:
        self._hist = cv2.Mat(np.ascontiguousarray(self.table, np.float32), wrap_channels=False)

    def llr_map(self, bgr: np.ndarray) -> np.ndarray:
        """Quantised LLR (uint8, 128 + 16*LLR) at 1/scale resolution."""
        check_frame(bgr)
        small = self.downscale(bgr)
        return cv2.calcBackProject([small], [0, 1, 2], self._hist, [0, 256, 0, 256, 0, 256], 1)

    def downscale(self, bgr: np.ndarray) -> np.ndarray:
        if self.scale == 1:
            return bgr
        h, w = bgr.shape[:2]
        return cv2.resize(bgr, (max(1, w // self.scale), max(1, h // self.scale)), interpolation=cv2.INTER_AREA)

    def mask(self, bgr: np.ndarray) -> np.ndarray:
        """Pixel mask (0/255) of the colour table, upscaled to the frame."""
        llr = self.llr_map(bgr)
        _, m = cv2.threshold(llr, self.pixel_thr - 1, 255, cv2.THRESH_BINARY)
        if self.scale != 1:
            m = cv2.resize(m, (bgr.shape[1], bgr.shape[0]), interpolation=cv2.INTER_NEAREST)
        return m

    def candidates(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int = 3
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[Region]]:
        """(small image, llr, |laplacian|, labels, regions) at 1/scale resolution."""
        small = self.downscale(bgr)
        llr = cv2.calcBackProject([small], [0, 1, 2], self._hist, [0, 256, 0, 256, 0, 256], 1)
        _, m = cv2.threshold(llr, self.pixel_thr - 1, 1, cv2.THRESH_BINARY)
        s2 = self.scale * self.scale
        labels, regs = regions(clean_mask(m, max(1, open_px)), max(1, min_area // s2), max_area // s2)
        gray = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
        lap = cv2.convertScaleAbs(cv2.Laplacian(gray, cv2.CV_16S, ksize=3))
        return small, llr, lap, labels, regs

    def probabilities(self, feats: np.ndarray) -> np.ndarray:
        if len(feats) == 0:
            return np.zeros(0)
        z = ((feats - self.mean) / self.std) @ self.w + self.b
        return 1.0 / (1.0 + np.exp(-np.clip(z, -30, 30)))

    def detect(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int = 3
               ) -> tuple[np.ndarray, np.ndarray, list[Region], list[float]]:
        """Accepted regions with probabilities, mapped back to frame pixels."""
        check_frame(bgr)
        small, llr, lap, labels, regs = self.candidates(bgr, min_area, max_area, open_px)
        feats = np.array([region_features(small, llr, lap, labels, r) for r in regs]).reshape(len(regs), -1)
        p = self.probabilities(feats)
        keep = [i for i in range(len(regs)) if p[i] >= self.region_thr]
        s = self.scale
        h, w = bgr.shape[:2]
        keep_lab = np.zeros(len(regs) + 1, np.int32)
        lut = {}
        for n, i in enumerate(keep, 1):
            lut[regs[i].label] = n
        lab_small = np.zeros_like(labels)
        out_regs: list[Region] = []
        for i in keep:
            r = regs[i]
            n = lut[r.label]
            x, y, bw, bh = r.box
            sub = labels[y:y + bh, x:x + bw]
            lab_small[y:y + bh, x:x + bw][sub == r.label] = n
            out_regs.append(Region(n, (x * s, y * s, bw * s, bh * s), r.area * s * s,
                                   ((r.centroid[0] + 0.5) * s - 0.5, (r.centroid[1] + 0.5) * s - 0.5),
                                   r.axis, r.elongation, r.length * s,
                                   ((r.bottom[0] + 0.5) * s - 0.5, (r.bottom[1] + 0.5) * s - 0.5), r.fill,
                                   (r.lowest + 1) * s - 1))
        del keep_lab
        lab = cv2.resize(lab_small, (w, h), interpolation=cv2.INTER_NEAREST) if s != 1 else lab_small
        m = ((lab > 0).astype(np.uint8)) * 255
        return m, lab, out_regs, [float(p[i]) for i in keep]

    def meta(self) -> dict[str, Any]:
        return {"kind": self.kind, "pixel_thr": int(self.pixel_thr), "region_thr": float(self.region_thr),
                "scale": int(self.scale), "features": list(FEATURES)}


def save_model(model: LinearModel | ColourRegionModel, path: Path | str, extra: dict[str, Any] | None = None) -> None:
    meta = {"format": FORMAT, "version": 1, **model.meta(), **(extra or {})}
    arrays: dict[str, np.ndarray] = {}
    if isinstance(model, ColourRegionModel):
        arrays = {"table": model.table.astype(np.uint8), "mean": model.mean, "std": model.std,
                  "w": model.w, "b": np.array([model.b])}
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
    if meta.get("version") != 1:
        raise ModelFileError(f"{path}: unsupported model version {meta.get('version')!r}")
    kind = meta.get("kind")
    try:
        if kind == "linear":
            return LinearModel(LinearColorRule(float(meta["x"]), float(meta["y"]), float(meta["z"]), float(meta["t"])))
        if kind == "colour-region":
            tbl = arrays["table"]
            if tbl.shape != (BINS, BINS, BINS):
                raise ModelFileError(f"{path}: colour table has shape {tbl.shape}, expected 32x32x32")
            return ColourRegionModel(tbl, arrays["mean"], arrays["std"], arrays["w"], float(arrays["b"][0]),
                                     int(meta["pixel_thr"]), float(meta["region_thr"]), int(meta["scale"]))
    except KeyError as e:
        raise ModelFileError(f"{path}: model file lacks {e}") from None
    raise ModelFileError(f"{path}: unknown model kind {kind!r}")
