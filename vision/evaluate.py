"""Object- and pixel-level evaluation on labelled images (Eqs. 5-6).

Overlap rule: a labelled shoot is *identified* when at least one pixel of
some detected target's region (the kept, cleaned component, not just its box)
lies inside the shoot's outline. A *misidentification* is a detected target
whose region overlaps no labelled shoot. ``R_i = identified / N`` and
``R_m = misidentified / N`` with ``N`` the number of labelled shoots (as in
the paper, both are relative to N, so R_m can exceed 1). Pixel precision,
recall and IoU compare the union of the kept regions with the union of the
outlines, summed over all images of a group.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable

import cv2
import numpy as np

from teapluck.vision.dataset import Dataset, Item, instance_masks, read_image
from teapluck.vision.stage import Analysis, VisionStage


@dataclass
class Counts:
    n_images: int = 0
    n_shoots: int = 0
    identified: int = 0
    n_targets: int = 0
    misidentified: int = 0
    tp_px: int = 0
    fp_px: int = 0
    fn_px: int = 0

    def add(self, o: "Counts") -> None:
        for k in asdict(self):
            setattr(self, k, getattr(self, k) + getattr(o, k))

    def summary(self) -> dict[str, Any]:
        n = max(self.n_shoots, 1)
        tp, fp, fn = self.tp_px, self.fp_px, self.fn_px
        return {"R_i": self.identified / n if self.n_shoots else 0.0,
                "R_m": self.misidentified / n if self.n_shoots else 0.0,
                "pixel_precision": tp / (tp + fp) if tp + fp else 0.0,
                "pixel_recall": tp / (tp + fn) if tp + fn else 0.0,
                "pixel_iou": tp / (tp + fp + fn) if tp + fp + fn else 0.0,
                **asdict(self)}


def score_image(an: Analysis, shoots: list[np.ndarray]) -> Counts:
    c = Counts(n_images=1, n_shoots=len(shoots), n_targets=len(an.targets))
    lab = an.labels
    hit_targets: set[int] = set()
    for s in shoots:
        ls = np.unique(lab[s > 0])
        ls = ls[ls > 0]
        if len(ls):
            c.identified += 1
            hit_targets.update(int(v) for v in ls)
    c.misidentified = sum(1 for t in an.target_labels if t not in hit_targets)
    pred = lab > 0
    gt = np.zeros(lab.shape, bool)
    for s in shoots:
        gt |= s > 0
    c.tp_px = int(np.count_nonzero(pred & gt))
    c.fp_px = int(np.count_nonzero(pred & ~gt))
    c.fn_px = int(np.count_nonzero(~pred & gt))
    return c


def draw_overlay(bgr: np.ndarray, an: Analysis, shoots: list[np.ndarray]) -> np.ndarray:
    """Detected pixels tinted magenta, labelled outlines in cyan, target
    boxes in yellow with their picking point (red dot) and confidence."""
    out = bgr.copy()
    sel = an.labels > 0
    out[sel] = (0.5 * out[sel] + 0.5 * np.array([255, 0, 255])).astype(np.uint8)
    for s in shoots:
        cnts, _ = cv2.findContours(s, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, cnts, -1, (255, 255, 0), 2)
    for t in an.targets:
        x, y, w, h = t.box
        cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), (0, 255, 255), 2)
        cv2.circle(out, (int(round(t.picking_point[0])), int(round(t.picking_point[1]))), 5, (0, 0, 255), -1)
        cv2.putText(out, f"{t.confidence:.2f}", (x, max(12, y - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (0, 255, 255), 1, cv2.LINE_AA)
    return out


@dataclass
class Report:
    total: Counts = field(default_factory=Counts)
    groups: dict[str, Counts] = field(default_factory=dict)
    images: dict[str, Counts] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def to_json(self, per_image: bool = False) -> dict[str, Any]:
        d = self.total.summary()
        d["groups"] = {g: c.summary() for g, c in self.groups.items()}
        d["warnings"] = list(self.warnings)
        d["n_warnings"] = len(self.warnings)
        if per_image:
            d["images"] = {k: c.summary() for k, c in self.images.items()}
        return d

    def table(self) -> str:
        rows = [("group", "images", "shoots", "R_i", "R_m", "px_P", "px_R", "px_IoU")]
        items = list(self.groups.items()) + [("all", self.total)]
        for g, c in items:
            s = c.summary()
            rows.append((g, str(c.n_images), str(c.n_shoots), f"{100 * s['R_i']:.1f}%", f"{100 * s['R_m']:.1f}%",
                         f"{s['pixel_precision']:.3f}", f"{s['pixel_recall']:.3f}", f"{s['pixel_iou']:.3f}"))
        wid = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = ["  ".join(v.ljust(wid[i]) if i == 0 else v.rjust(wid[i]) for i, v in enumerate(r)) for r in rows]
        lines.insert(1, "-" * len(lines[0]))
        return "\n".join(lines)


def evaluate(stage: VisionStage, ds: Dataset, items: Iterable[Item] | None = None,
             overlays: Path | None = None, resize: float = 1.0) -> Report:
    rep = Report(warnings=list(ds.warnings))
    if overlays is not None:
        overlays.mkdir(parents=True, exist_ok=True)
    for it in (ds.items if items is None else items):
        img = read_image(it.image_path, rep.warnings)
        shoots = instance_masks(it, img.shape[:2], rep.warnings)
        if resize != 1.0:
            size = (int(round(img.shape[1] * resize)), int(round(img.shape[0] * resize)))
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            shoots = [cv2.resize(s, size, interpolation=cv2.INTER_NEAREST) for s in shoots]
            shoots = [s for s in shoots if s.any()]
        an = stage.analyse(img)
        c = score_image(an, shoots)
        rep.images[it.name] = c
        rep.groups.setdefault(it.group, Counts()).add(c)
        rep.total.add(c)
        if overlays is not None:
            cv2.imwrite(str(overlays / f"{it.name}.jpg"), draw_overlay(img, an, shoots))
    rep.groups = dict(sorted(rep.groups.items()))
    return rep
