"""Labelled image sets for fitting and evaluation.

Two layouts are read:

* **YOLO segmentation** (the tea_shoot set): ``DIR/images/NAME.{jpg,png,...}``
  with ``DIR/labels/NAME.txt``; each label line is ``class x1 y1 x2 y2 ...``
  with polygon vertices normalised to 0..1. Every class counts as tender.
* **Image + mask pairs**: ``NAME.png`` (or .jpg) next to ``NAME_mask.png``, or
  ``DIR/images/NAME.*`` with ``DIR/masks/NAME.png``; nonzero mask pixels are
  tender, and each 8-connected mask component is one labelled shoot.

Problems are reported, never raised from deep inside: a file that is not an
image, a grayscale/4-channel/16-bit image or a malformed label line raises
:class:`DatasetError` naming the file (and line); a label without its image or
an image without its label is skipped with a counted warning; polygon vertices
outside the image are clipped with a counted warning.

The group key of an image (Tables 2-4) is its file-name prefix up to the first
``_`` (the camera in tea_shoot), its sub-folder, or a value from a CSV
``name,group`` mapping.
"""
from __future__ import annotations

import contextlib
import csv
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from teapluck.vision.segment import ImageFormatError, check_frame
from teapluck.vocab.errors import DataError

IMAGE_EXT = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


class DatasetError(DataError, ValueError):
    """A dataset file is missing, unreadable or malformed (message names it)."""


@dataclass
class Item:
    name: str
    image_path: Path
    label_path: Path | None = None  # YOLO polygons
    mask_path: Path | None = None  # image+mask pair
    group: str = ""


@dataclass
class Dataset:
    root: Path
    items: list[Item]
    warnings: list[str] = field(default_factory=list)

    def groups(self) -> dict[str, list[Item]]:
        out: dict[str, list[Item]] = {}
        for it in self.items:
            out.setdefault(it.group, []).append(it)
        return dict(sorted(out.items()))


def default_root() -> Path | None:
    """The tea_shoot development set: $TEAPLUCK_TEA_SHOOT or <repo>/../shared/data/tea_shoot."""
    env = os.environ.get("TEAPLUCK_TEA_SHOOT")
    if env:
        return Path(env) if Path(env).is_dir() else None
    p = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "tea_shoot"
    return p if p.is_dir() else None


def camera_of(name: str) -> str:
    return name.split("_", 1)[0]


def read_image(path: Path | str, warnings: list[str] | None = None) -> np.ndarray:
    """BGR uint8 H x W x 3, or :class:`DatasetError` saying what is wrong.
    A truncated or corrupt JPEG that still decodes (to a partial image) adds
    a warning naming the file to ``warnings``."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    with _decoder_messages() as said:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if warnings is not None:
        warnings += [f"{path}: {m} (evaluated on what decoded)" for m in said]
    if img is None:
        raise DatasetError(f"{path}: not a readable image")
    try:
        check_frame(img, str(path))  # the one place that says what a frame must be
    except ImageFormatError as e:
        raise DatasetError(str(e)) from e
    return img


_DECODER_WARNINGS = ("Corrupt JPEG data", "Premature end of JPEG file", "libpng warning", "Invalid SOS")


@contextlib.contextmanager
def _decoder_messages() -> Iterator[list[str]]:
    """What the image decoders (libjpeg, libpng) print on the process's
    stderr while the block runs, as a list of lines -- their only report of
    a damaged file that still decodes. Other stderr output is passed on."""
    said: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no file descriptor 2 (an embedded interpreter)
        yield said
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield said
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read(1 << 16).decode("utf-8", "replace")
    for line in text.splitlines():
        if line.startswith(_DECODER_WARNINGS):
            said.append(line.strip())
        elif line.strip():
            sys.stderr.write(line + "\n")


def read_mask(path: Path, shape: tuple[int, int]) -> np.ndarray:
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise DatasetError(f"{path}: not a readable mask image")
    if m.ndim == 3:
        m = m.max(axis=2)
    if m.shape != shape:
        raise DatasetError(f"{path}: mask is {m.shape[1]}x{m.shape[0]}, image is {shape[1]}x{shape[0]}")
    return (m > 0).astype(np.uint8)


def read_polygons(path: Path, width: int, height: int, warnings: list[str] | None = None
                  ) -> list[np.ndarray]:
    """Polygons in pixel coordinates (float, N x 2) from a YOLO-seg label file."""
    polys: list[np.ndarray] = []
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: cannot read label file ({e})") from None
    for ln, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            vals = [float(v) for v in parts[1:]]
            int(float(parts[0]))
        except ValueError:
            raise DatasetError(f"{path}:{ln}: not a YOLO segmentation line (non-numeric value)") from None
        if len(vals) % 2 or len(vals) < 6:
            raise DatasetError(f"{path}:{ln}: need 'class x1 y1 x2 y2 x3 y3 ...' (>= 3 vertices, "
                               f"even number of coordinates), got {len(vals)} coordinates")
        xy = np.array(vals, np.float64).reshape(-1, 2)
        if not np.all(np.isfinite(xy)):
            raise DatasetError(f"{path}:{ln}: non-finite coordinate")
        if (xy < 0).any() or (xy > 1).any():
            if (xy < -0.5).any() or (xy > 1.5).any():
                raise DatasetError(f"{path}:{ln}: polygon far outside the image (coordinates must be 0..1)")
            if warnings is not None:
                warnings.append(f"{path}:{ln}: polygon vertices outside the image, clipped")
            xy = np.clip(xy, 0, 1)
        polys.append(xy * [width, height])
    return polys


def instance_masks(item: Item, shape: tuple[int, int], warnings: list[str] | None = None
                   ) -> list[np.ndarray]:
    """One 0/1 mask per labelled shoot (empty polygons dropped)."""
    h, w = shape
    out: list[np.ndarray] = []
    if item.label_path is not None:
        for poly in read_polygons(item.label_path, w, h, warnings):
            m = np.zeros((h, w), np.uint8)
            cv2.fillPoly(m, [np.round(poly).astype(np.int32)], 1)
            if m.any():
                out.append(m)
    elif item.mask_path is not None:
        m = read_mask(item.mask_path, (h, w))
        n, lab = cv2.connectedComponents(m, connectivity=8)
        out = [(lab == i).astype(np.uint8) for i in range(1, n)]
    return out


def _group_map(csv_path: Path) -> dict[str, str]:
    try:
        with open(csv_path, newline="") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    except OSError as e:
        raise DatasetError(f"{csv_path}: cannot read group CSV ({e})") from None
    out = {}
    for i, r in enumerate(rows, 1):
        if len(r) < 2:
            raise DatasetError(f"{csv_path}:{i}: need 'name,group'")
        if i == 1 and r[0].strip().lower() in ("name", "file", "image"):
            continue
        out[Path(r[0].strip()).stem] = r[1].strip()
    return out


def load_dataset(root: Path | str, group_by: str = "prefix") -> Dataset:
    """Pair images with labels under ``root``. ``group_by`` is ``prefix``,
    ``folder``, ``none`` or a path to a ``name,group`` CSV file."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: not a directory")
    warnings: list[str] = []
    items: list[Item] = []
    img_dir, lab_dir, mask_dir = root / "images", root / "labels", root / "masks"
    if img_dir.is_dir() and (lab_dir.is_dir() or mask_dir.is_dir()):
        imgs = {p.stem: p for p in sorted(img_dir.rglob("*")) if p.suffix.lower() in IMAGE_EXT}
        if lab_dir.is_dir():
            others = {p.stem: p for p in sorted(lab_dir.rglob("*.txt"))}
            kind, field_, missing = "label", "label_path", "label file"
        else:
            others = {p.stem: p for p in sorted(mask_dir.rglob("*")) if p.suffix.lower() in IMAGE_EXT}
            kind, field_, missing = "mask", "mask_path", "mask"
        for stem in sorted(set(others) - set(imgs)):
            warnings.append(f"{others[stem]}: {kind} without its image, skipped")
        for stem in sorted(imgs):
            if stem in others:
                items.append(Item(stem, imgs[stem], **{field_: others[stem]}))
            else:
                warnings.append(f"{imgs[stem]}: image without its {missing}, skipped")
    else:
        files = sorted(p for p in root.rglob("*") if p.suffix.lower() in IMAGE_EXT)
        by_key = {(p.parent, p.stem): p for p in files}
        for p in files:
            if p.stem.endswith("_mask"):
                if (p.parent, p.stem[:-5]) not in by_key:
                    warnings.append(f"{p}: mask without its image, skipped")
                continue
            mp = by_key.get((p.parent, p.stem + "_mask"))
            if mp is None:
                warnings.append(f"{p}: image without its mask (NAME_mask.png), skipped")
                continue
            items.append(Item(p.stem, p, mask_path=mp))
    if not items:
        extra = f" ({len(warnings)} warnings: {warnings[0]} ...)" if warnings else ""
        raise DatasetError(f"{root}: empty dataset: no image with its labels found{extra}")
    gmap = _group_map(Path(group_by)) if group_by not in ("prefix", "folder", "none") else None
    for it in items:
        if gmap is not None:
            it.group = gmap.get(it.name, "?")
        elif group_by == "prefix":
            it.group = camera_of(it.name)
        elif group_by == "folder":
            rel = it.image_path.parent.relative_to(root)
            parts = [p for p in rel.parts if p != "images"]
            it.group = "/".join(parts) or "."
        else:
            it.group = "all"
    return Dataset(root, items, warnings)
