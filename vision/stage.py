"""The configured vision stage: frame -> targets, a pure function.

``VisionStage.from_config`` builds the paper's rule from (x, y, z, t) when
``model = "linear"``, loads ``model_file`` (an ``.npz``, see :mod:`.model`,
or a learned ``.onnx``, see :mod:`.learned.model`) when ``model = "file"``,
and the learned model shipped with the package when ``model = "default"``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from teapluck.vision.detect import Region, sort_targets, target_order, to_target
from teapluck.vision.model import ColourRegionModel, LinearModel, load_model
from teapluck.vision.segment import LinearColorRule, compiled_kernels
from teapluck.vision.targets import Target


@dataclass
class Analysis:
    """Everything one frame produced: what evaluation and overlays need."""

    mask: np.ndarray  # 0/255 pixel mask
    labels: np.ndarray  # int32 label image of the kept regions' pixels
    regions: list[Region]
    targets: tuple[Target, ...]
    target_labels: tuple[int, ...]  # label of each target, in target order


class VisionStage:
    def __init__(self, rule: "LinearColorRule | LinearModel | ColourRegionModel", min_area: int = 40,
                 max_area: int = 200_000, open_px: int = 3, pick: str = "below") -> None:
        self.model = LinearModel(rule) if isinstance(rule, LinearColorRule) else rule
        self.min_area, self.max_area, self.open_px, self.pick = min_area, max_area, open_px, pick
        compiled_kernels()  # numba's import and compilation now, not on the first frame

    @property
    def rule(self) -> LinearColorRule | None:
        return self.model.rule if isinstance(self.model, LinearModel) else None

    @classmethod
    def from_config(cls, vc: Any) -> "VisionStage":
        """From a :class:`teapluck.runtime.config.VisionConfig`."""
        kind = getattr(vc, "model", "linear")
        if kind == "default":
            from teapluck.vision.learned.model import LearnedModel, default_path
            return cls(LearnedModel.from_file(default_path(), name="default"), vc.min_area, vc.max_area)
        if kind == "file":
            return cls(load_model(vc.model_file), vc.min_area, vc.max_area)
        return cls(LinearColorRule(vc.x, vc.y, vc.z, vc.t), vc.min_area, vc.max_area)

    def segment(self, bgr: np.ndarray) -> np.ndarray:
        return self.model.mask(bgr)

    def analyse(self, bgr: np.ndarray) -> Analysis:
        own = getattr(self.model, "analyse", None)  # an instance model makes its own targets and labels
        if own is not None:
            m, lab, targets, labels = own(bgr, self.min_area, self.max_area)
            return Analysis(m, lab, [], targets, labels)
        m, lab, regs, conf = self.model.detect(bgr, self.min_area, self.max_area, self.open_px)
        pairs = sorted(((to_target(r, c, pick=self.pick), r.label) for r, c in zip(regs, conf)),
                       key=lambda p: target_order(p[0]))
        return Analysis(m, lab, regs, tuple(p[0] for p in pairs), tuple(p[1] for p in pairs))

    def __call__(self, bgr: np.ndarray) -> tuple[Target, ...]:
        """Targets of one frame (same as ``analyse(bgr).targets``, without
        building the label image when the model has a fast path)."""
        fast = getattr(self.model, "targets", None)
        if fast is not None:
            return fast(bgr, self.min_area, self.max_area, self.open_px, self.pick)
        return sort_targets(list(self.analyse(bgr).targets))
