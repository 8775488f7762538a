"""Colour segmentation: the paper's linear rule (Eq. 1, fitted as Eq. 4).

A pixel is tender leaf when ``x*R + y*G + z*B >= T``; the paper's fitted
values are x=0.764, y=0.392, z=-1.157, T=90.3. Ties (score exactly T) are
tender: the rule is ``>=``. Frames are BGR uint8 (OpenCV's order) unless
``rgb=True``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PAPER_RULE = (0.764, 0.392, -1.157, 90.3)


class ImageFormatError(ValueError):
    """The frame is not an H x W x 3 uint8 image."""


def check_frame(img: np.ndarray, name: str = "frame") -> None:
    if not isinstance(img, np.ndarray):
        raise ImageFormatError(f"{name}: expected a numpy array, got {type(img).__name__}")
    if img.dtype != np.uint8:
        raise ImageFormatError(f"{name}: expected dtype uint8, got {img.dtype}")
    if img.ndim != 3 or img.shape[2] != 3:
        raise ImageFormatError(f"{name}: expected an H x W x 3 colour image, got shape {img.shape}")


@dataclass(frozen=True)
class LinearColorRule:
    """Eq. 1 with parameters (x, y, z, T)."""

    x: float = PAPER_RULE[0]
    y: float = PAPER_RULE[1]
    z: float = PAPER_RULE[2]
    t: float = PAPER_RULE[3]

    def score_reference(self, img: np.ndarray, rgb: bool = False) -> np.ndarray:
        """float64 x*R + y*G + z*B, the reference every fast path must match."""
        check_frame(img)
        f = img.astype(np.float64)
        r, g, b = (f[..., 0], f[..., 1], f[..., 2]) if rgb else (f[..., 2], f[..., 1], f[..., 0])
        return self.x * r + self.y * g + self.z * b

    def mask_reference(self, img: np.ndarray, rgb: bool = False) -> np.ndarray:
        return (self.score_reference(img, rgb) >= self.t).astype(np.uint8) * 255

    def mask(self, img: np.ndarray, rgb: bool = False) -> np.ndarray:
        """Binary mask (0/255 uint8), exactly equal to :meth:`mask_reference`.

        For fixed (G, B) the rule is a threshold on R, so a 256x256 table of
        the smallest R that passes (computed once, with the same float64
        arithmetic as the reference) reduces each pixel to one lookup and
        one comparison.
        """
        check_frame(img)
        tbl = self._table()
        if rgb:
            r, g, b = img[..., 0], img[..., 1], img[..., 2]
        else:
            b, g, r = img[..., 0], img[..., 1], img[..., 2]
        idx = (g.astype(np.uint16) << 8) | b
        lo, hi = tbl
        rr = r.astype(np.int16)
        return (((rr >= lo[idx]) & (rr <= hi[idx])).astype(np.uint8)) * 255

    def _table(self) -> tuple[np.ndarray, np.ndarray]:
        cached = _TABLES.get(self)
        if cached is not None:
            return cached
        v = np.arange(256, dtype=np.float64)
        # score[g, b, r] in the reference's evaluation order: (x*r + y*g) + z*b
        score = (self.x * v[None, None, :] + self.y * v[:, None, None]) + self.z * v[None, :, None]
        ok = score >= self.t  # [g, b, r]
        any_ok = ok.any(axis=2)
        lo = np.where(any_ok, ok.argmax(axis=2), 256).astype(np.int16)
        hi = np.where(any_ok, 255 - ok[:, :, ::-1].argmax(axis=2), -1).astype(np.int16)
        out = (lo.reshape(-1), hi.reshape(-1))
        _TABLES[self] = out
        return out


_TABLES: dict[LinearColorRule, tuple[np.ndarray, np.ndarray]] = {}
