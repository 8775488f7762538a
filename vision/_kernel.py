"""Compiled kernels (numba) for the per-frame loops numpy and OpenCV do
slowly: the linear colour rule over every pixel, and the colour-region
model's per-region sums and tree descent.

Loaded by :func:`teapluck.vision.segment.compiled_kernels`; without numba
both callers keep their numpy/OpenCV paths, with the same results.

The mask: each pixel is decided with the reference's own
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


@njit(cache=True, nogil=True, boundscheck=False)
def tree_leaves(X: np.ndarray, roots: np.ndarray, feat: np.ndarray, thr: np.ndarray, child: np.ndarray,
                depth: int, out: np.ndarray) -> None:
    """``out[i, t]``: the leaf that row ``i`` of ``X`` reaches in tree ``t``
    (go right unless ``x <= threshold``, so NaN goes right). The same descent
    as :meth:`~teapluck.vision.regionfeat.TreeEnsemble.leaves_numpy`: a leaf
    is its own child (threshold +inf), so every descent takes ``depth``
    steps; each step moves every tree of the row one level, so the CPU
    overlaps the trees' loads (one tree at a time, stopping at its leaf,
    was no faster than numpy: each step waited for the one before)."""
    n, trees = X.shape[0], roots.size
    for i in range(n):
        for t in range(trees):
            out[i, t] = roots[t]
        for _ in range(depth):  # a step of every tree at a time: independent loads, not one long chain
            for t in range(trees):
                node = out[i, t]
                x = X[i, feat[node]]
                out[i, t] = child[2 * node + (0 if x <= thr[node] else 1)]


@njit(cache=True, nogil=True, boundscheck=False)
def label_sums(lab: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    """``out[lab[j], c] += rows[c, j]`` for every pixel ``j`` in order: what
    ``np.bincount(lab, weights=rows[c])`` adds, in the same order (so the
    same float64 sums), for all quantities ``c`` in one pass."""
    for j in range(lab.size):
        r = lab[j]
        for c in range(rows.shape[0]):
            out[r, c] += rows[c, j]


def warm_up() -> None:
    """Compile every kernel (or load it from numba's cache) now."""
    mask_into(np.zeros(3, np.uint8), np.empty(1, np.uint8), 1.0, 1.0, 1.0, 0.0, False)
    one = np.zeros(1, np.int64)
    tree_leaves(np.zeros((1, 1)), one, one, np.full(1, np.inf), np.zeros(2, np.int64), 1, np.empty((1, 1), np.int64))
    label_sums(one, np.zeros((1, 1)), np.zeros((1, 1)))
