"""The configured vision stage: frame -> targets, a pure function.

``VisionStage.from_config`` builds the paper's rule from (x, y, z, t) when
``model = "linear"``, loads ``model_file`` (an ``.npz``, see :mod:`.model`,
or a learned ``.onnx``, see :mod:`.learned.model`) when ``model = "file"``,
and the learned model shipped with the package when ``model = "default"``.
:attr:`VisionStage.identity` says which model it is (kind, name, SHA-256), so
a log can record it and a replay can tell whether it would rebuild the same one.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teapluck.vision.detect import Region, sort_targets, target_order, to_target
from teapluck.vision.model import ColourRegionModel, LinearModel, load_model
from teapluck.vision.segment import LinearColorRule, compiled_kernels
from teapluck.vocab.targets import Target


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
        self.source: tuple[Path, str] | None = None  # (model file, SHA-256 of its bytes) it was loaded from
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
            stage = cls(load_model(vc.model_file), vc.min_area, vc.max_area)
            stage.source = (Path(vc.model_file), file_sha256(vc.model_file))  # the bytes it loaded
            return stage
        return cls(LinearColorRule(vc.x, vc.y, vc.z, vc.t), vc.min_area, vc.max_area)

    @property
    def identity(self) -> dict[str, str]:
        """Which model this stage runs: ``{"kind", "name", "sha256"}``.

        The SHA-256 is the model's own when it provides one (a learned model:
        of its file's bytes), else that of the file it was loaded from, else
        (the paper's rule built from parameters) that of its canonical
        parameter JSON. Equal identities mean the same model, whatever path
        or process it came from."""
        return model_identity(self.model, self.source)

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


def file_sha256(path: Path | str) -> str:
    """SHA-256 (hex) of a file's bytes, read in 1 MB pieces."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def model_identity(model: Any, source: tuple[Path, str] | None = None) -> dict[str, str]:
    """:attr:`VisionStage.identity` of ``model``, loaded from ``source`` =
    (file, SHA-256 of its bytes) if it came from a file."""
    kind = str(getattr(model, "kind", type(model).__name__))
    sha = getattr(model, "sha256", None)
    name = getattr(model, "name", None)
    if sha is None and source is not None:
        sha = source[1]
        name = name or source[0].name
    if sha is None:
        if isinstance(model, LinearModel):
            r = model.rule
            params: dict[str, Any] = {"x": r.x, "y": r.y, "z": r.z, "t": r.t}
            name = name or "paper rule " + " ".join(f"{k}={v:g}" for k, v in params.items())
        else:  # a model built in code: its parameters are what it is
            params = model.meta() if hasattr(model, "meta") else {"kind": kind}
        sha = hashlib.sha256(json.dumps(params, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    return {"kind": kind, "name": str(name or kind), "sha256": str(sha)}


def identity_of(vc: Any) -> dict[str, str]:
    """The identity of the stage ``from_config(vc)`` would build, without
    compiling anything for the paper's rule (a replay check asks this)."""
    if getattr(vc, "model", "linear") == "linear":
        return model_identity(LinearModel(LinearColorRule(vc.x, vc.y, vc.z, vc.t)))
    return VisionStage.from_config(vc).identity
