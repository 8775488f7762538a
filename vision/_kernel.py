"""The linear colour rule as one compiled pass over the frame (numba).

Imported lazily by :mod:`.segment`, which falls back to its OpenCV path when
numba is not installed. Each pixel is decided with the reference's own
float64 arithmetic in the reference's order, ``(x*R + y*G) + z*B >= T``,
so the result equals :meth:`LinearColorRule.score_reference` bit for bit
with no band of undecided pixels to settle: numba compiles without
fast-math, so LLVM neither contracts the multiply-adds into FMAs nor
reorders the sum. The all-2^24-colour test holds it to that.

One pass reads the 6 MB frame once and writes the 2 MB mask once; LLVM
vectorises the loop. ``nogil``: the camera thread runs it while the core
thread keeps dispatching. ``cache``: compiled once per machine and kept on
disk (numba's cache directory), not at every start.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, boundscheck=False)
def mask_into(flat: np.ndarray, out: np.ndarray, x: float, y: float, z: float, t: float, rgb: bool) -> None:
    """``out[k] = 255 if (x*R + y*G) + z*B >= t else 0`` for pixel ``k`` of
    the interleaved uint8 pixels ``flat`` (BGR, or RGB with ``rgb``)."""
    n = out.size
    if rgb:
        for k in range(n):
            s = (x * np.float64(flat[3 * k]) + y * np.float64(flat[3 * k + 1])) + z * np.float64(flat[3 * k + 2])
            out[k] = 255 if s >= t else 0
    else:
        for k in range(n):
            s = (x * np.float64(flat[3 * k + 2]) + y * np.float64(flat[3 * k + 1])) + z * np.float64(flat[3 * k])
            out[k] = 255 if s >= t else 0
