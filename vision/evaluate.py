"""Evaluation on labelled images: instance scores first, the paper's rule kept.

Instance scores (see :mod:`.instances`): targets and labelled shoot outlines
matched one to one, greedily by IoU, at IoU >= 0.5 and >= 0.25 (recall,
precision, F1); picking-point hits (pick recall and precision); COCO-style
mask AP50 with targets ranked by confidence, pooled over the images of a
group. They all work from :class:`~teapluck.vision.stage.Analysis` (the label
image of the targets), so the paper's rule, the colour-region model and a
learned instance model are scored alike.

The paper's overlap rule (Eqs. 5-6) is kept as ``R_i``/``R_m``: a shoot is
*identified* when one pixel of any target lies inside its outline, and a
target that overlaps no shoot is a *misidentification*; both are relative to
the number of shoots N (R_m can exceed 1). One region spread over many shoots
"identifies" all of them, which is why the instance scores come first.
Pixel precision/recall/IoU compare the union of the targets with the union
of the outlines, summed over a group's images.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Iterable

import cv2
import numpy as np

from teapluck.vision.dataset import Dataset, Item, instance_masks, read_image
from teapluck.vision.instances import ImageMatch, average_precision, match_image, target_index_image
from teapluck.vision.stage import Analysis, VisionStage

KEYS = ("inst_recall_50", "inst_precision_50", "inst_f1_50", "inst_recall_25", "inst_precision_25",
        "pick_recall", "pick_precision", "mask_ap50", "R_i", "R_m", "n_shoots", "n_targets")


@dataclass
class Counts:
    """Summable counts of one image, group or set (and the AP ranking data)."""

    n_images: int = 0
    n_shoots: int = 0
    n_targets: int = 0
    matched_50: int = 0
    matched_25: int = 0
    pick_hits: int = 0
    identified: int = 0
    misidentified: int = 0
    tp_px: int = 0
    fp_px: int = 0
    fn_px: int = 0
    ap_conf: list[np.ndarray] = field(default_factory=list, repr=False)
    ap_tp: list[np.ndarray] = field(default_factory=list, repr=False)

    def add(self, o: "Counts") -> None:
        for f in fields(self):
            if f.name.startswith("ap_"):
                getattr(self, f.name).extend(getattr(o, f.name))
            else:
                setattr(self, f.name, getattr(self, f.name) + getattr(o, f.name))

    def counts(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self) if not f.name.startswith("ap_")}

    def mask_ap50(self) -> float:
        conf = np.concatenate(self.ap_conf) if self.ap_conf else np.zeros(0)
        tp = np.concatenate(self.ap_tp) if self.ap_tp else np.zeros(0, bool)
        return average_precision(conf, tp, self.n_shoots)

    def summary(self) -> dict[str, Any]:
        ns, nt = self.n_shoots, self.n_targets

        def ratio(a: int, b: int) -> float:
            return a / b if b else 0.0

        r50, p50 = ratio(self.matched_50, ns), ratio(self.matched_50, nt)
        tp, fp, fn = self.tp_px, self.fp_px, self.fn_px
        return {"inst_recall_50": r50, "inst_precision_50": p50,
                "inst_f1_50": 2 * r50 * p50 / (r50 + p50) if r50 + p50 else 0.0,
                "inst_recall_25": ratio(self.matched_25, ns), "inst_precision_25": ratio(self.matched_25, nt),
                "pick_recall": ratio(self.pick_hits, ns), "pick_precision": ratio(self.pick_hits, nt),
                "mask_ap50": self.mask_ap50(),
                "R_i": ratio(self.identified, ns), "R_m": ratio(self.misidentified, ns),
                "pixel_precision": ratio(tp, tp + fp), "pixel_recall": ratio(tp, tp + fn),
                "pixel_iou": ratio(tp, tp + fp + fn), **self.counts()}


def match_analysis(an: Analysis, shoots: list[np.ndarray]) -> tuple[np.ndarray, ImageMatch]:
    """The target index image of ``an`` (k = ``an.targets[k-1]``) and its matchings."""
    tidx = target_index_image(an.labels, an.target_labels)
    conf = np.array([t.confidence for t in an.targets], np.float64)
    pts = np.array([t.picking_point for t in an.targets], np.float64).reshape(-1, 2)
    return tidx, match_image(tidx, conf, pts, shoots)


def score_image(an: Analysis, shoots: list[np.ndarray], matched: tuple[np.ndarray, ImageMatch] | None = None
                ) -> Counts:
    tidx, m = matched if matched is not None else match_analysis(an, shoots)
    c = Counts(n_images=1, n_shoots=len(shoots), n_targets=len(an.targets),
               matched_50=len(m.match_50), matched_25=len(m.match_25), pick_hits=len(m.picks),
               ap_conf=[m.confidence], ap_tp=[m.ap_tp])
    inter = m.table.inter
    c.identified = int(np.count_nonzero(inter.sum(axis=0) > 0)) if inter.size else 0
    c.misidentified = int(np.count_nonzero(inter.sum(axis=1) == 0)) if inter.size else len(an.targets)
    pred = tidx > 0
    gt = np.zeros(tidx.shape, bool)
    for s in shoots:
        gt |= s > 0
    c.tp_px = int(np.count_nonzero(pred & gt))
    c.fp_px = int(np.count_nonzero(pred)) - c.tp_px
    c.fn_px = int(np.count_nonzero(gt)) - c.tp_px
    return c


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
        return format_table(list(self.groups.items()) + [("all", self.total)])


def format_table(rows_in: list[tuple[str, Counts]]) -> str:
    """Text table: instance scores first, then the paper's rule and pixel IoU."""
    head = ("group", "images", "shoots", "targets", "R@.5", "P@.5", "F1@.5", "R@.25", "P@.25", "pickR", "pickP",
            "AP50", "paper R_i", "paper R_m", "px_IoU")
    rows = [head]
    for g, c in rows_in:
        s = c.summary()
        rows.append((g, str(c.n_images), str(c.n_shoots), str(c.n_targets),
                     *(f"{s[k]:.3f}" for k in ("inst_recall_50", "inst_precision_50", "inst_f1_50", "inst_recall_25",
                                               "inst_precision_25", "pick_recall", "pick_precision", "mask_ap50")),
                     f"{100 * s['R_i']:.1f}%", f"{100 * s['R_m']:.1f}%", f"{s['pixel_iou']:.3f}"))
    wid = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(v.ljust(wid[i]) if i == 0 else v.rjust(wid[i]) for i, v in enumerate(r)) for r in rows]
    lines.insert(1, "-" * len(lines[0]))
    lines.append("R/P/F1 @.5, @.25: one-to-one IoU matching; pickR/pickP: picking point within 0.35*sqrt(area) of a "
                 "shoot, one to one; paper R_i/R_m: the paper's one-pixel overlap rule")
    return "\n".join(lines)


def evaluate(stage: VisionStage, ds: Dataset, items: Iterable[Item] | None = None,
             overlays: Path | None = None, resize: float = 1.0) -> Report:
    from teapluck.vision.overlay import draw_overlay

    rep = Report(warnings=list(ds.warnings))
    if overlays is not None:
        overlays.mkdir(parents=True, exist_ok=True)
    for it in (ds.items if items is None else items):
        img = read_image(it.image_path)
        shoots = instance_masks(it, img.shape[:2], rep.warnings)
        if resize != 1.0:
            size = (int(round(img.shape[1] * resize)), int(round(img.shape[0] * resize)))
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            shoots = [cv2.resize(s, size, interpolation=cv2.INTER_NEAREST) for s in shoots]
            shoots = [s for s in shoots if s.any()]
        an = stage.analyse(img)
        matched = match_analysis(an, shoots)
        c = score_image(an, shoots, matched)
        rep.images[it.name] = c
        rep.groups.setdefault(it.group, Counts()).add(c)
        rep.total.add(c)
        if overlays is not None:
            cv2.imwrite(str(overlays / f"{it.name}.jpg"), draw_overlay(img, an, shoots, matched))
    rep.groups = dict(sorted(rep.groups.items()))
    return rep
