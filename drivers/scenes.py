"""Synthetic canopy scenes with known ground truth.

Yellow-green tender shoots (a bud and two young leaves) on brown stems over
darker mature foliage and soil, at known positions. Lighting (strong light
washes colours out, shade darkens and cools them), tea variety (a hue shift
of the shoots) and growth stage (shoot size) are parameters, so the vision
stage can be tested where the paper says it struggles. Rendering is a pure
function of (scene, seed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

LIGHTING = {
    # (gain, offset, blue lift) applied to the whole image, BGR order
    "normal": (1.0, 0.0, 0.0),
    "strong": (1.25, 55.0, 40.0),
    "shade": (0.6, 0.0, 12.0),
}


@dataclass(frozen=True)
class Shoot:
    """One tender shoot: ``pick`` is the true picking point on its stem (px)."""

    id: int
    x: float  # centre of the bud, px
    y: float
    size: float  # bud length, px
    angle: float  # degrees from vertical
    pick: tuple[float, float]
    remnant: bool = False  # torn: only the lower leaf is left
    reach_px: float = 0.0  # the finger also holds it this far from ``pick`` (0: the rig's grip tolerance)


@dataclass
class Scene:
    width: int = 640
    height: int = 480
    shoots: list[Shoot] = field(default_factory=list)
    lighting: str = "normal"
    variety_hue: float = 0.0  # degrees of hue shift of the shoots
    seed: int = 0

    @classmethod
    def random(cls, rng: np.random.Generator, width: int = 640, height: int = 480,
               n: int = 12, lighting: str = "normal", variety_hue: float = 0.0,
               stage: float = 1.0) -> "Scene":
        """``n`` shoots spread over the frame without overlapping; ``stage``
        scales their size (early spring < 1 < late)."""
        shoots: list[Shoot] = []
        tries = 0
        while len(shoots) < n and tries < 50 * n:
            tries += 1
            size = float(rng.uniform(0.045, 0.07) * height * stage)
            x = float(rng.uniform(0.08, 0.92) * width)
            y = float(rng.uniform(0.12, 0.75) * height)
            if any((x - s.x) ** 2 + (y - s.y) ** 2 < (1.9 * (size + s.size)) ** 2 for s in shoots):
                continue
            ang = float(rng.uniform(-20, 20))
            dx, dy = np.sin(np.radians(ang)), np.cos(np.radians(ang))
            pick = (x - dx * size * 0.6, y + dy * size * 0.6)
            shoots.append(Shoot(len(shoots), x, y, size, ang, (round(pick[0], 3), round(pick[1], 3))))
        return cls(width, height, shoots, lighting, variety_hue, int(rng.integers(0, 2**31)))

    def without(self, shoot_id: int, remnant: bool = False) -> "Scene":
        """The scene after a pluck: the shoot is gone, or only a remnant stays."""
        out = []
        for s in self.shoots:
            if s.id != shoot_id:
                out.append(s)
            elif remnant:
                out.append(replace(s, remnant=True))
        return replace(self, shoots=out)

    def grip(self, s: Shoot, x: float, y: float) -> tuple[float, float]:
        """The finger placed at (x, y) px and shoot ``s``: (how far from its
        stem, where along the stem it closes), px: its picking point."""
        return math.hypot(s.pick[0] - x, s.pick[1] - y), y - s.pick[1]

    def next_bush(self, rng: np.random.Generator, n: int) -> "Scene":
        """The scene of a fresh bush: ``n`` new shoots, the same lighting and variety."""
        return Scene.random(rng, self.width, self.height, n, self.lighting, self.variety_hue)

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """(BGR uint8 image, ground-truth mask of tender pixels)."""
        rng = np.random.default_rng(self.seed)
        h, w = self.height, self.width
        # mature foliage: dark green, blotchy
        base = np.empty((h, w, 3), np.float32)
        base[...] = (35, 80, 45)  # BGR
        blot = cv2.GaussianBlur(rng.normal(0, 1, (h // 8 + 1, w // 8 + 1)).astype(np.float32), (0, 0), 1.2)
        blot = cv2.resize(blot, (w, h), interpolation=cv2.INTER_LINEAR)
        base += blot[..., None] * np.array([8, 22, 10], np.float32)
        img = np.clip(base, 0, 255).astype(np.uint8)
        # mature leaves: darker ellipses
        for _ in range(int(w * h / 2500)):
            c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
            ax = (int(rng.uniform(10, 28)), int(rng.uniform(5, 12)))
            col = tuple(int(v) for v in (rng.uniform(20, 45), rng.uniform(55, 95), rng.uniform(25, 50)))
            cv2.ellipse(img, c, ax, float(rng.uniform(0, 180)), 0, 360, col, -1, cv2.LINE_AA)
        # soil along the bottom
        soil_top = int(h * 0.88)
        img[soil_top:] = (45, 65, 90)
        img[soil_top:] = np.clip(img[soil_top:].astype(np.int16)
                                 + rng.integers(-12, 12, img[soil_top:].shape), 0, 255).astype(np.uint8)
        mask = np.zeros((h, w), np.uint8)
        shoot_bgr = _shoot_colour(self.variety_hue)
        for s in self.shoots:
            dx, dy = np.sin(np.radians(s.angle)), np.cos(np.radians(s.angle))
            # brown stem from below the picking point up into the bud
            p0 = (int(s.pick[0] - dx * s.size * 1.2), int(s.pick[1] + dy * s.size * 1.2))
            p1 = (int(s.x), int(s.y))
            cv2.line(img, p0, p1, (40, 75, 115), max(2, int(s.size * 0.12)), cv2.LINE_AA)
            layer = np.zeros((h, w), np.uint8)
            if not s.remnant:
                cv2.ellipse(layer, (int(s.x), int(s.y - dy * s.size * 0.25)),
                            (max(2, int(s.size * 0.22)), max(3, int(s.size * 0.6))),
                            -s.angle, 0, 360, 255, -1)
            for side in (-1, 1):  # two young leaves
                if s.remnant and side == 1:
                    continue
                lx = s.x + side * s.size * 0.38
                ly = s.y + dy * s.size * 0.2
                cv2.ellipse(layer, (int(lx), int(ly)), (max(2, int(s.size * 0.42)), max(2, int(s.size * 0.18))),
                            -s.angle + side * 35, 0, 360, 255, -1)
            img[layer > 0] = shoot_bgr
            mask |= layer
        # lighting
        gain, off, blue = LIGHTING[self.lighting]
        f = img.astype(np.float32) * gain + off
        f[..., 0] += blue
        img = np.clip(f, 0, 255).astype(np.uint8)
        return img, mask


def _shoot_colour(hue_shift: float) -> tuple[int, int, int]:
    """Tender yellow-green, BGR; a variety shifts its hue."""
    px = np.uint8([[[55, 200, 175]]])  # B, G, R
    hsv = cv2.cvtColor(px, cv2.COLOR_BGR2HSV).astype(np.int16)
    hsv[..., 0] = (hsv[..., 0] + int(round(hue_shift / 2))) % 180
    out = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
    return int(out[0]), int(out[1]), int(out[2])
