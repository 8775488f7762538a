"""Targets of plain images, written for people and programs to check.

For each image ``NAME`` it writes ``DIR/NAME.png``, a 16-bit instance label
image at the image's size (0 = background, k = the k-th target), and
``DIR/NAME.json`` ``{"targets": [{"box", "area", "centroid",
"picking_point", "confidence"}, ...]}`` in label order, so target k of the
JSON is label k of the PNG. No labels are needed: a folder of a user's own
camera frames works.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import cv2
import numpy as np

from teapluck.vision.dataset import IMAGE_EXT, DatasetError, read_image
from teapluck.vision.instances import target_index_image
from teapluck.vision.stage import Analysis, VisionStage
from teapluck.vocab.errors import DataError

MAX_TARGETS = 65535  # what a 16-bit label image can number


class PredictError(DataError, ValueError):
    """The inputs or the output folder cannot be used (message names them)."""


@dataclass
class PredictResult:
    written: list[str] = field(default_factory=list)  # image names done
    n_targets: int = 0
    warnings: list[str] = field(default_factory=list)


def list_images(inputs: Iterable[str | Path], warnings: list[str]) -> list[Path]:
    """Image files named, or found at the top level of named folders (sorted).
    Files in a folder that are not images by their name are counted warnings;
    a named path that does not exist is an error."""
    out: list[Path] = []
    for p in map(Path, inputs):
        if p.is_dir():
            for f in sorted(p.iterdir()):
                if f.is_dir():
                    continue
                if f.suffix.lower() in IMAGE_EXT:
                    out.append(f)
                else:
                    warnings.append(f"{f}: not an image file (extension {f.suffix or 'none'}), skipped")
        elif p.is_file():
            out.append(p)
        else:
            raise PredictError(f"{p}: no such file or folder")
    return out


def label_image(an: Analysis) -> np.ndarray:
    """uint16 image: k where a pixel belongs to ``an.targets[k-1]``."""
    if len(an.targets) > MAX_TARGETS:
        raise PredictError(f"{len(an.targets)} targets do not fit a 16-bit label image")
    return target_index_image(an.labels, an.target_labels).astype(np.uint16)


def check_out_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise PredictError(f"{out}: --out must be a folder, this is a file")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise PredictError(f"{out}: cannot create the output folder ({e.strerror or e})") from None


def predict(stage: VisionStage, inputs: Iterable[str | Path], out: Path,
            overlays: Path | None = None) -> PredictResult:
    """Run ``stage`` on every image and write the label PNG and JSON of each."""
    from teapluck.vision.overlay import draw_overlay

    out = Path(out)
    res = PredictResult()
    images = list_images(inputs, res.warnings)
    check_out_dir(out)
    if overlays is not None:
        check_out_dir(overlays)
    seen: dict[str, Path] = {}
    for path in images:
        name = path.stem
        if name in seen:
            res.warnings.append(f"{path}: same name as {seen[name]}, skipped")
            continue
        try:
            img = read_image(path)
        except DatasetError as e:
            res.warnings.append(f"{e}, skipped")
            continue
        seen[name] = path
        an = stage.analyse(img)
        lab = label_image(an)
        if not cv2.imwrite(str(out / f"{name}.png"), lab):
            raise PredictError(f"{out / (name + '.png')}: cannot write the label image")
        try:
            (out / f"{name}.json").write_text(json.dumps({"image": str(path), "targets": [
                t.to_dict() for t in an.targets]}, indent=1) + "\n")
        except OSError as e:
            raise PredictError(f"{out / (name + '.json')}: cannot write ({e.strerror or e})") from None
        if overlays is not None:
            suffix = "_overlay" if overlays == out else ""
            cv2.imwrite(str(overlays / f"{name}{suffix}.jpg"), draw_overlay(img, an, []))
        res.written.append(name)
        res.n_targets += len(an.targets)
    return res
