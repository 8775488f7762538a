"""Scenes from labelled real canopy tiles, for the simulated rig.

The synthetic cartoons of :mod:`teapluck.drivers.scenes` mean nothing to a learned model; a
:class:`TileScene` shows the simulated camera a real tile instead. Each
labelled shoot outline becomes a :class:`~teapluck.drivers.scenes.Shoot` of
the world (the simulation draws its stem's physical properties as for any
shoot), with its picking point at the stem end of the outline's main axis.
The finger holds a shoot when it is placed within ``REACH * sqrt(area)`` px of
its outline (the picking-point hit of ``teapluck-vision eval``), closing on
the stem just beyond the outline's edge, on leaf tissue inside it.
Plucking a shoot fills its outline from its surroundings (``cv2.inpaint`` on a
slightly dilated mask), so the camera no longer sees it; a torn shoot keeps
the stem-end part of its outline. When few shoots are left the world moves on
to the next tile, as it moves on to a new synthetic bush.

A :class:`TileSet` is a folder in one of the layouts
:func:`teapluck.vision.dataset.load_dataset` reads (``images/`` + ``labels/``
YOLO polygons, or image + mask pairs), or a single tile with its label file.
Every tile is shown at the size of the first one.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from teapluck.drivers.camera import _quiet_opencv, _restore_opencv
from teapluck.drivers.scenes import Shoot
from teapluck.vision.dataset import (
    IMAGE_EXT,
    DatasetError,
    Item,
    instance_masks,
    load_dataset,
    read_image,
    read_polygons,
)
from teapluck.vocab.errors import DataError

STEM_OFFSET_PX = 2.0  # the picking point sits this far beyond the outline's stem end
REACH = 0.35  # the finger holds a shoot placed within REACH * sqrt(area) px of its outline
REMNANT_KEEP = 0.4  # a torn shoot keeps this fraction of its length, from the stem end


class SceneError(DataError, ValueError):
    """A scene source that cannot be used (message names it and why)."""


@dataclass(frozen=True)
class _Tile:
    name: str
    image: Path
    label: Path | None = None
    mask: Path | None = None


class TileSet:
    """Labelled tiles to show in turn; :meth:`scene` builds tile ``i``."""

    def __init__(self, root: Path, tiles: list[_Tile], size: tuple[int, int]) -> None:
        self.root, self.tiles, self.size = root, tiles, size  # size: (width, height)

    def __len__(self) -> int:
        return len(self.tiles)

    @classmethod
    def load(cls, path: str | Path) -> "TileSet":
        """A folder of labelled tiles, or one tile; :class:`SceneError` for a
        missing path, a folder without labelled images, an unreadable image or
        label file."""
        p = Path(path)
        if p.is_dir():
            try:
                ds = load_dataset(p, group_by="none")
            except DatasetError as e:
                raise SceneError(f"scene {p}: {e}") from None
            tiles = [_Tile(it.name, it.image_path, it.label_path, it.mask_path) for it in ds.items]
        elif p.is_file():
            if p.suffix.lower() not in IMAGE_EXT:
                raise SceneError(f"scene {p}: not an image ({', '.join(IMAGE_EXT)}) or a folder of labelled tiles")
            looked = [p.with_suffix(".txt"), p.parent.parent / "labels" / f"{p.stem}.txt"]
            label = next((q for q in looked if q.is_file()), None)
            if label is None:
                raise SceneError(f"scene {p}: no label file for this tile (looked for "
                                 f"{' and '.join(str(q) for q in looked)})")
            tiles = [_Tile(p.stem, p, label)]
        else:
            raise SceneError(f"scene {p}: no such file or folder")
        size = None
        for t in tiles:
            if not t.image.is_file():
                raise SceneError(f"scene {p}: {t.image}: no such file")
            prev = _quiet_opencv()
            try:  # a cheap look (1/8 scale): is it an image?
                img = cv2.imread(str(t.image), cv2.IMREAD_REDUCED_COLOR_8 if size else cv2.IMREAD_COLOR)
            finally:
                _restore_opencv(prev)
            if img is None:
                raise SceneError(f"scene {p}: {t.image} is not a readable image")
            size = size or (img.shape[1], img.shape[0])
            if t.label is not None:
                try:
                    read_polygons(t.label, 1, 1)
                except DatasetError as e:
                    raise SceneError(f"scene {p}: {e}") from None
        assert size is not None
        return cls(p, tiles, size)

    def scene(self, index: int, tries: int | None = None) -> "TileScene":
        """The scene of tile ``index`` (modulo the count); a tile without
        shoots is passed over for the next."""
        w, h = self.size
        for k in range(tries or len(self.tiles)):
            i = (index + k) % len(self.tiles)
            t = self.tiles[i]
            try:
                img = read_image(t.image)
                masks = instance_masks(Item(t.name, t.image, t.label, t.mask), img.shape[:2])
            except DatasetError as e:
                raise SceneError(f"scene {self.root}: {e}") from None
            if (img.shape[1], img.shape[0]) != (w, h):
                img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
                masks = [cv2.resize(m, (w, h), interpolation=cv2.INTER_NEAREST) for m in masks]
            shoots, crops = [], {}
            for m in masks:
                made = _shoot(len(shoots), m)
                if made is not None:
                    crops[made[0].id] = made[1]
                    shoots.append(made[0])
            if shoots:
                return TileScene(w, h, shoots, img, tiles=self, index=i, crops=crops)
        raise SceneError(f"scene {self.root}: no tile with a labelled shoot")


def _shoot(sid: int, m: np.ndarray) -> tuple[Shoot, tuple[int, int, np.ndarray]] | None:
    """A world shoot from one outline mask, and the mask's crop (x0, y0, crop)."""
    ys, xs = np.nonzero(m)
    if xs.size < 3:
        return None
    cx, cy = float(xs.mean()), float(ys.mean())
    pts = np.stack([xs - cx, ys - cy]).astype(np.float64)
    evals, evecs = np.linalg.eigh(np.cov(pts))
    ax = evecs[:, int(np.argmax(evals))]
    if ax[1] < 0 or (ax[1] == 0 and ax[0] < 0):
        ax = -ax  # point the axis down the image: the stem end is below, as the rule assumes
    proj = ax @ pts
    lo, hi = float(proj.min()), float(proj.max())
    end = proj >= hi - 1.0  # the outline's stem end: its last pixels along the axis
    ex, ey = float(xs[end].mean()), float(ys[end].mean())
    pick = (ex + float(ax[0]) * STEM_OFFSET_PX, ey + float(ax[1]) * STEM_OFFSET_PX)
    angle = float(np.degrees(np.arctan2(-float(ax[0]), float(ax[1]))))  # degrees from vertical, as Shoot's
    shoot = Shoot(sid, round(cx, 3), round(cy, 3), round(hi - lo, 3), round(angle, 3),
                  (round(pick[0], 3), round(pick[1], 3)), reach_px=round(REACH * float(np.sqrt(xs.size)), 3))
    x0, y0 = int(xs.min()), int(ys.min())
    return shoot, (x0, y0, m[y0:int(ys.max()) + 1, x0:int(xs.max()) + 1].astype(np.uint8))


@dataclass
class TileScene:
    """One real tile as the world's scene (see the module docstring)."""

    width: int
    height: int
    shoots: list[Shoot]
    image: np.ndarray  # the pixels now (plucked shoots filled in)
    lighting: str = "normal"
    variety_hue: float = 0.0
    seed: int = 0
    tiles: TileSet | None = None
    index: int = 0
    crops: dict[int, tuple[int, int, np.ndarray]] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.tiles.tiles[self.index].name if self.tiles is not None else ""

    def shoot_mask(self, shoot_id: int) -> np.ndarray:
        """0/1 full-frame mask of one shoot's outline."""
        x0, y0, c = self.crops[shoot_id]
        m = np.zeros((self.height, self.width), np.uint8)
        m[y0:y0 + c.shape[0], x0:x0 + c.shape[1]] = c
        return m

    def grip(self, s: Shoot, x: float, y: float) -> tuple[float, float]:
        """The finger placed at (x, y) px and shoot ``s``: (how far from its
        outline, 0 on it; where along the stem it closes), px. The stem leaves
        the outline at its edge, so the jaws close on it ``STEM_OFFSET_PX``
        beyond the edge; closer in they close on leaves, further out on the
        stem lower down (as :mod:`vision.evaluate` counts a picking point
        within reach of the outline as a hit)."""
        x0, y0, c = self.crops[s.id]
        ix, iy = int(round(x)) - x0, int(round(y)) - y0
        if 0 <= ix < c.shape[1] and 0 <= iy < c.shape[0] and c[iy, ix]:
            depth = float(cv2.distanceTransform(np.pad(c, 1), cv2.DIST_L2, 3)[iy + 1, ix + 1])
            return 0.0, -depth - STEM_OFFSET_PX
        ys, xs = np.nonzero(c)
        off = float(np.sqrt(((xs + x0 - x) ** 2 + (ys + y0 - y) ** 2).min()))
        return off, off - STEM_OFFSET_PX

    def without(self, shoot_id: int, remnant: bool = False) -> "TileScene":
        """The scene after a pluck: the shoot's pixels filled from around it
        (all of them, or all but the stem-end part when it tore)."""
        s = next((s for s in self.shoots if s.id == shoot_id), None)
        if s is None:
            return self
        x0, y0, crop = self.crops[shoot_id]
        gone = crop.copy()
        if remnant:
            ys, xs = np.nonzero(crop)
            dx, dy = -np.sin(np.radians(s.angle)), np.cos(np.radians(s.angle))  # down the shoot
            along = (xs + x0 - s.x) * dx + (ys + y0 - s.y) * dy
            keep = along >= along.max() - REMNANT_KEEP * max(along.max() - along.min(), 1.0)
            gone[ys[keep], xs[keep]] = 0
        image = _fill(self.image, gone, x0, y0, max(3, int(round(0.08 * np.sqrt(crop.sum())))))
        shoots = [replace(t, remnant=True) if t.id == shoot_id else t
                  for t in self.shoots if t.id != shoot_id or remnant]
        crops = dict(self.crops)
        if remnant:
            crops[shoot_id] = (x0, y0, crop - gone)  # what is left of it
        else:
            del crops[shoot_id]
        return replace(self, shoots=shoots, image=image, crops=crops)

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """(BGR uint8 image, mask of the shoots still there, remnants too), like :meth:`Scene.render`."""
        mask = np.zeros((self.height, self.width), np.uint8)
        for s in self.shoots:
            x0, y0, c = self.crops[s.id]
            mask[y0:y0 + c.shape[0], x0:x0 + c.shape[1]] |= c * 255
        return self.image, mask

    def next_bush(self, rng: np.random.Generator, n: int) -> "TileScene":
        """The next tile (the world moved on)."""
        assert self.tiles is not None
        return self.tiles.scene(self.index + 1)


def _fill(image: np.ndarray, crop: np.ndarray, x0: int, y0: int, grow: int) -> np.ndarray:
    """``image`` with the crop's pixels (dilated by ``grow``) inpainted from
    their surroundings; only a window around them is worked on, and a large
    shoot at a reduced scale (inpainting costs its area times the radius
    squared), the fill then scaled back into the mask alone."""
    h, w = image.shape[:2]
    pad = 3 * grow + 8
    ax, ay = max(0, x0 - pad), max(0, y0 - pad)
    bx, by = min(w, x0 + crop.shape[1] + pad), min(h, y0 + crop.shape[0] + pad)
    m = np.zeros((by - ay, bx - ax), np.uint8)
    m[y0 - ay:y0 - ay + crop.shape[0], x0 - ax:x0 - ax + crop.shape[1]] = crop * 255
    m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1)))
    win = np.ascontiguousarray(image[ay:by, ax:bx])
    scale = min(1.0, 48.0 / max(1.0, float(np.sqrt(crop.sum()))))  # a shoot ~48 px across at most
    if scale < 1.0:
        size = (max(1, round(win.shape[1] * scale)), max(1, round(win.shape[0] * scale)))
        small = cv2.inpaint(cv2.resize(win, size, interpolation=cv2.INTER_AREA),
                            (cv2.resize(m, size, interpolation=cv2.INTER_AREA) > 0).astype(np.uint8) * 255,
                            3, cv2.INPAINT_TELEA)
        filled = cv2.resize(small, (win.shape[1], win.shape[0]), interpolation=cv2.INTER_LINEAR)
    else:
        filled = cv2.inpaint(win, m, 3, cv2.INPAINT_TELEA)
    out = image.copy()
    sub = out[ay:by, ax:bx]
    sub[m > 0] = filled[m > 0]
    return out
