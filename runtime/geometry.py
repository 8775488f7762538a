"""Camera pixels to positioner millimetres: a planar homography.

The picking point is found in image pixels; the positioner moves in its own
millimetres. On a plane (the canopy's working height) the two are tied by a
3x3 homography, fitted from at least four point pairs (``cv2.findHomography``)
and stored in the configuration (``positioner.homography``).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from teapluck.vocab.errors import DataError


class CalibrationError(DataError, ValueError):
    """The point pairs cannot define a homography."""


class Homography:
    def __init__(self, matrix: Sequence[Sequence[float]]) -> None:
        h = np.asarray(matrix, dtype=np.float64)
        if h.shape != (3, 3) or not np.all(np.isfinite(h)) or abs(np.linalg.det(h)) < 1e-12:
            raise CalibrationError("homography must be a finite, invertible 3x3 matrix")
        self.matrix = h

    def apply(self, x: float, y: float) -> tuple[float, float]:
        v = self.matrix @ np.array([x, y, 1.0])
        return float(v[0] / v[2]), float(v[1] / v[2])

    def to_list(self) -> list[list[float]]:
        return [[float(v) for v in row] for row in self.matrix]

    @classmethod
    def fit(cls, pixels: Sequence[Sequence[float]], mm: Sequence[Sequence[float]]
            ) -> tuple["Homography", float]:
        """Least-squares fit; returns the homography and the RMS reprojection
        error in mm. Rejects fewer than four pairs and degenerate (collinear
        or repeated) point sets."""
        import cv2

        src = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        dst = np.asarray(mm, dtype=np.float64).reshape(-1, 2)
        if len(src) != len(dst):
            raise CalibrationError(f"{len(src)} pixel points but {len(dst)} positioner points")
        if len(src) < 4:
            raise CalibrationError(f"need at least 4 point pairs, got {len(src)}")
        for name, pts in (("pixel", src), ("positioner", dst)):
            c = pts - pts.mean(axis=0)
            sv = np.linalg.svd(c, compute_uv=False)
            if sv[-1] < 1e-6 * max(sv[0], 1e-12):
                raise CalibrationError(f"the {name} points are collinear or repeated: "
                                       "pick points spread over the working area")
        h, _ = cv2.findHomography(src, dst, 0)
        if h is None:
            raise CalibrationError("no homography fits these points")
        hom = cls(h)
        proj = np.array([hom.apply(*p) for p in src])
        rms = float(np.sqrt(np.mean(np.sum((proj - dst) ** 2, axis=1))))
        return hom, rms
