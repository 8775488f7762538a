"""The configured vision stage: frame -> targets, a pure function."""
from __future__ import annotations

from typing import Any

import numpy as np

from teapluck.vision.detect import find_targets
from teapluck.vision.segment import LinearColorRule
from teapluck.vision.targets import Target


class VisionStage:
    def __init__(self, rule: LinearColorRule, min_area: int = 40, max_area: int = 200_000) -> None:
        self.rule = rule
        self.min_area, self.max_area = min_area, max_area

    @classmethod
    def from_config(cls, vc: Any) -> "VisionStage":
        """From a :class:`teapluck.runtime.config.VisionConfig`."""
        return cls(LinearColorRule(vc.x, vc.y, vc.z, vc.t), vc.min_area, vc.max_area)

    def segment(self, bgr: np.ndarray) -> np.ndarray:
        return self.rule.mask(bgr)

    def __call__(self, bgr: np.ndarray) -> tuple[Target, ...]:
        return find_targets(self.segment(bgr), self.min_area, self.max_area)
