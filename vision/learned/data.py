"""Training samples for the instance network (numpy/OpenCV; no torch).

Each tile is read once, with its shoots painted into one instance label image.
A sample is a random square crop taken at a random zoom around the model's
scale (cameras sit at very different distances), with a random flip/quarter
turn and a colour jitter (per-channel gain = white balance, brightness,
gamma, saturation), because the cameras' colour casts differ, then, for a
model with ``colour="median"``, the same per-channel median normalisation as
the run time (:func:`~.model.prepare`). Its targets,
at half the crop's resolution, are the foreground and a seed map (see
:mod:`.post`): each shoot's distance to its own outline divided by that
shoot's largest (``"outline"``), or its geodesic closeness to the shoot's
centre (``"centre"``), with
a per-pixel loss weight: 1 everywhere, or (``ref_px`` > 0) each shoot's
pixels weighted by ``ref_px`` over the shoot's whole area at the target
resolution, so that a small shoot counts as much as a large one, as it does
in the one-to-one scores.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from teapluck.vision.dataset import Item, instance_masks, read_image
from teapluck.vision.learned.model import colour_gains


@dataclass
class Tile:
    name: str
    group: str
    bgr: np.ndarray
    labels: np.ndarray  # int16 (int32 past 32,000 shoots) instance label image, 0 = background
    shoots: list[np.ndarray]  # the shoot masks, kept for scoring only (``keep_shoots``)
    areas: np.ndarray | None = None  # pixels of each shoot in the tile, by label (areas[0] = background)

    def __post_init__(self) -> None:
        if self.areas is None:
            self.areas = np.bincount(self.labels.ravel().astype(np.int64))


def load_tiles(items: list[Item], keep_shoots: bool = False) -> list[Tile]:
    out = []
    for it in items:
        img = read_image(it.image_path)
        shoots = instance_masks(it, img.shape[:2])
        lab = np.zeros(img.shape[:2], np.int16 if len(shoots) < 32000 else np.int32)
        for k, s in enumerate(shoots, 1):
            lab[s > 0] = k
        out.append(Tile(it.name, it.group, img, lab, shoots if keep_shoots else []))
    return out


SHOOT_WEIGHTS = ("instance", "pixel")  # the loss weightings of training; the first is the default
WEIGHT_CLIP = (0.25, 4.0)  # the instance weights' range, so that a speck cannot dominate nor a large shoot vanish


def ref_area(tiles: list[Tile], scale: float) -> float:
    """The median shoot's area at the targets' resolution (half the model's scale)."""
    a = np.concatenate([t.areas[1:][t.areas[1:] > 0] for t in tiles] or [np.zeros(0)])
    return float(np.median(a)) * (scale / 2) ** 2 if len(a) else 0.0


def distance_targets(lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(foreground 0/1 float32, per-shoot normalised outline distance float32) of a label image."""
    fg = (lab > 0).astype(np.float32)
    dt = np.zeros(lab.shape, np.float32)
    ids = np.unique(lab)
    for k in ids[ids > 0]:
        m = (lab == k).astype(np.uint8)
        x, y, w, h = cv2.boundingRect(m)
        crop = np.pad(m[y:y + h, x:x + w], 1)
        d = cv2.distanceTransform(crop, cv2.DIST_L2, 3)[1:-1, 1:-1]
        top = float(d.max())
        if top > 0:
            sub = dt[y:y + h, x:x + w]
            sel = crop[1:-1, 1:-1] > 0
            sub[sel] = d[sel] / top
    return fg, dt


_STEPS = [(dy, dx, float(np.hypot(dy, dx))) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]


def centre_targets(lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(foreground 0/1 float32, per-shoot geodesic closeness to the shoot's
    centre float32) of a label image: 1 at the centre (the shoot's pixel
    nearest its centroid among those at least half its largest outline
    distance inside), falling linearly with the 8-connected path length
    inside the shoot to 0 at its farthest pixel; pieces of a shoot that no
    path reaches get 0. Every threshold leaves one connected core per shoot
    (a geodesic ball), where the outline distance gives a multi-lobed shoot
    a core per lobe."""
    lab = np.ascontiguousarray(lab)
    h, w = lab.shape
    fg = (lab > 0).astype(np.float32)
    g = np.full((h + 2, w + 2), np.inf, np.float32)
    ids = np.unique(lab)
    for k in ids[ids > 0]:
        m = (lab == k).astype(np.uint8)
        x, y, bw, bh = cv2.boundingRect(m)
        inside = m[y:y + bh, x:x + bw]
        d = cv2.distanceTransform(np.pad(inside, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        yy, xx = np.nonzero(inside)
        cy, cx = yy.mean(), xx.mean()
        ys, xs = np.nonzero(d >= 0.5 * d.max())
        j = int(np.argmin((ys - cy) ** 2 + (xs - cx) ** 2))
        g[y + ys[j] + 1, x + xs[j] + 1] = 0.0
    padded = np.zeros((h + 2, w + 2), lab.dtype)
    padded[1:-1, 1:-1] = lab
    # the cost of a step into each pixel from each neighbour: its length within one shoot, inf across shoots
    cost = [np.where((padded[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx] == lab) & (lab > 0), np.float32(c), np.inf
                     ).astype(np.float32) for dy, dx, c in _STEPS]
    inner = g[1:-1, 1:-1]
    for _ in range(2 * (h + w)):
        before = inner.copy()
        for (dy, dx, _c), cst in zip(_STEPS, cost):
            np.minimum(inner, g[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx] + cst, out=inner)
        if np.array_equal(before, inner):
            break
    reached = np.isfinite(inner)
    far = np.zeros(int(lab.max()) + 1, np.float32)
    np.maximum.at(far, lab[reached].astype(np.int64), inner[reached])
    close = np.zeros((h, w), np.float32)
    close[reached] = 1.0 - inner[reached] / np.maximum(far[lab[reached].astype(np.int64)], 1.0)
    return fg, close


SEED_MAPS = {"centre": centre_targets, "outline": distance_targets}  # the second map's target, by name
DEFAULT_SEED_MAP = "centre"


DEFAULT_ZOOM = (0.55, 1.8)  # the crops' zoom range around the model's scale (log-uniform)


def parse_zoom(text: str) -> tuple[float, float]:
    """``"LO,HI"`` -> (lo, hi), with 0.1 <= lo <= 1 <= hi <= 10; ValueError naming the text otherwise."""
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{text!r}: two numbers LO,HI, e.g. 0.55,1.8") from None
    if not 0.1 <= lo <= 1 <= hi <= 10:
        raise ValueError(f"{text!r}: needs 0.1 <= LO <= 1 <= HI <= 10")
    return lo, hi


@dataclass(frozen=True)
class Augment:
    zoom: tuple[float, float] = DEFAULT_ZOOM  # around the model's scale, log-uniform
    gain: float = 0.2  # per-channel gain 1 +- gain
    bright: float = 0.3
    gamma: tuple[float, float] = (0.7, 1.4)
    sat: tuple[float, float] = (0.6, 1.4)


def colour_jitter(rgb: np.ndarray, rng: np.random.Generator, a: Augment) -> np.ndarray:
    """rgb float32 0..1, H x W x 3 -> jittered copy."""
    g = (1 + rng.uniform(-a.gain, a.gain, 3)) * (1 + rng.uniform(-a.bright, a.bright))
    x = np.clip(rgb * g.astype(np.float32), 0, 1)
    x = x ** np.float32(rng.uniform(*a.gamma))
    grey = x.mean(axis=2, keepdims=True)
    x = np.clip(grey + (x - grey) * np.float32(rng.uniform(*a.sat)), 0, 1)
    return x


def sample(tile: Tile, rng: np.random.Generator, scale: float, crop: int, aug: Augment | None,
           colour: str = "", ref_px: float = 0.0, seed_map: str = DEFAULT_SEED_MAP
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(3 x crop x crop float32 RGB, foreground, seed map, loss weight) with
    the targets at crop/2. Without ``aug``: the crop at the model's scale, no
    jitter. ``ref_px`` > 0 weights each shoot by ``ref_px`` / its area at the
    targets' resolution (clipped to WEIGHT_CLIP); 0 weights every pixel 1.
    ``seed_map`` names the second target (:data:`SEED_MAPS`)."""
    h, w = tile.labels.shape
    z = scale * (float(np.exp(rng.uniform(np.log(aug.zoom[0]), np.log(aug.zoom[1])))) if aug else 1.0)
    src = int(round(crop / z))
    sw, sh = min(src, w), min(src, h)
    x0, y0 = int(rng.integers(0, w - sw + 1)), int(rng.integers(0, h - sh + 1))
    dw, dh = min(crop, int(round(sw * z))), min(crop, int(round(sh * z)))
    img = cv2.resize(tile.bgr[y0:y0 + sh, x0:x0 + sw], (dw, dh), interpolation=cv2.INTER_AREA)
    lab = cv2.resize(tile.labels[y0:y0 + sh, x0:x0 + sw], (dw // 2, dh // 2), interpolation=cv2.INTER_NEAREST)
    rgb = np.zeros((crop, crop, 3), np.float32)
    rgb[:dh, :dw] = img[:, :, ::-1] * np.float32(1 / 255)
    full = np.zeros((crop // 2, crop // 2), tile.labels.dtype)
    full[:dh // 2, :dw // 2] = lab
    if aug is not None:
        rgb[:dh, :dw] = colour_jitter(rgb[:dh, :dw], rng, aug)
    if colour == "median":
        valid = rgb[:dh, :dw]
        valid *= colour_gains((valid * 255 + 0.5).astype(np.uint8))
    if aug is not None:
        k = int(rng.integers(4))
        rgb, full = np.rot90(rgb, k), np.rot90(full, k)
        if rng.random() < 0.5:
            rgb, full = rgb[:, ::-1], full[:, ::-1]
    full = np.ascontiguousarray(full)
    fg, dt = SEED_MAPS[seed_map](full)
    if ref_px > 0:
        lut = np.clip(ref_px / np.maximum(tile.areas * (z / 2) ** 2, 1e-6), *WEIGHT_CLIP).astype(np.float32)
        lut[0] = 1.0
        weight = lut[full]
    else:
        weight = np.ones(full.shape, np.float32)
    return np.ascontiguousarray(rgb.transpose(2, 0, 1)), fg, dt, weight
