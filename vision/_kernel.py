"""Compiled kernels (numba) for the per-frame loops numpy and OpenCV do
slowly: the linear colour rule over every pixel, the colour-region
model's per-region sums and tree descent, and the detector's connected
components (stats only).

Loaded by :func:`teapluck.vision.segment.compiled_kernels`; without numba
every caller keeps its numpy/OpenCV path, with the same results.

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
def feature_sums(lab: np.ndarray, xs: np.ndarray, ys: np.ndarray, at: np.ndarray, img: np.ndarray,
                 local: np.ndarray, hsv: np.ndarray, llr: np.ndarray, local_llr: np.ndarray, lap: np.ndarray,
                 cx: np.ndarray, cy: np.ndarray, x0: int, y0: int, out: np.ndarray) -> None:
    """The colour-region features' per-region sums in one pass over the
    candidate pixels, without the per-pixel quantity arrays: ``out[r, :]``
    for region ``r`` gets, in :data:`~teapluck.vision.regionfeat.SUMS`
    order, the sums of dx², dy², dx·dy, per channel c the pixel, its
    square, its 9x9 mean and its HSV value, then the LLR, its square, its
    9x9 mean, |Laplacian|, and the counts of LLR >= 1 and >= 2.

    Pixel ``j`` is in region ``lab[j]`` at crop position (``xs[j]``,
    ``ys[j]``) and at flat index ``at[j]`` of the filtered images (crop plus
    margin); ``hsv`` is per pixel. Each quantity is computed with the same
    float64 operations as the numpy path (``dx = xs + (x0 - cx)``, squares
    as products) and added in pixel order, so the sums equal
    ``np.bincount`` over those arrays (which adds in pixel order too) bit
    for bit (tested). Why fused: building the 21 per-pixel arrays, stacking
    and summing them was a quarter of a colour-region frame's time."""
    for j in range(lab.size):
        r = lab[j]
        b = at[j]
        dx = np.float64(xs[j]) + (np.float64(x0) - cx[r - 1])
        dy = np.float64(ys[j]) + (np.float64(y0) - cy[r - 1])
        out[r, 0] += dx * dx
        out[r, 1] += dy * dy
        out[r, 2] += dx * dy
        for c in range(3):
            v = np.float64(img[b, c])
            out[r, 3 + 4 * c] += v
            out[r, 4 + 4 * c] += v * v
            out[r, 5 + 4 * c] += np.float64(local[b, c])
            out[r, 6 + 4 * c] += np.float64(hsv[j, c])
        ll = np.float64(llr[b])
        out[r, 15] += ll
        out[r, 16] += ll * ll
        out[r, 17] += np.float64(local_llr[b])
        out[r, 18] += np.float64(lap[b])
        out[r, 19] += 1.0 if ll >= 1.0 else 0.0
        out[r, 20] += 1.0 if ll >= 2.0 else 0.0


@njit(cache=True, nogil=True, boundscheck=False)
def _root(parent: np.ndarray, i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]  # path halving
        i = parent[i]
    return i


@njit(cache=True, nogil=True, boundscheck=False)
def component_stats(m: np.ndarray, m64: np.ndarray, occupied: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """8-connected components of the nonzero pixels of the C-contiguous
    uint8 ``m``: (stats, centroids) as ``cv2.connectedComponentsWithStats``
    gives them (``x, y, w, h, area`` int32; centroid = exact integer pixel
    sum / area in float64), row 0 zeros, components in raster order of their
    first pixel.

    Runs, not pixels: each row's runs of foreground are found (eight empty
    pixels at a time through ``m64``, the same rows as uint64 words, when
    the width is a multiple of 8; rows with ``occupied`` false are skipped
    whole), joined by union-find to the runs of the row above that touch
    them (8-connected: overlap widened by one pixel), and the stats are
    summed per run (faster than OpenCV's labelling with stats on dense
    canopy masks: ``benchmarks/README.md``). The run arrays are sized for
    the worst case (every other pixel) up front: growing them inside the
    loop made numba keep reference counts per pixel, many times slower."""
    h, w = m.shape
    words = m64.shape[1] if m64.shape[0] == h else 0
    cap = h * ((w + 1) // 2)
    start = np.empty(cap, np.int32)
    stop = np.empty(cap, np.int32)
    row = np.empty(cap, np.int32)
    parent = np.empty(cap, np.int32)
    n = 0
    prev_lo = 0
    prev_hi = 0
    for y in range(h):
        lo = n
        if occupied[y]:
            j = prev_lo
            x = 0
            while x < w:
                if (x & 7) == 0 and (x >> 3) < words and m64[y, x >> 3] == 0:
                    x += 8
                    continue
                if m[y, x] == 0:
                    x += 1
                    continue
                s = x
                x += 1
                while x < w and m[y, x] != 0:
                    x += 1
                start[n] = s
                stop[n] = x
                row[n] = y
                parent[n] = n
                while j < prev_hi and stop[j] < s:  # ends left of s - 1: touches no later run either
                    j += 1
                k = j
                while k < prev_hi and start[k] <= x:  # starts at or left of x: touches [s - 1, x]
                    a = _root(parent, n)
                    b = _root(parent, k)
                    if a < b:  # the root of a set is its first run
                        parent[b] = a
                    elif b < a:
                        parent[a] = b
                    k += 1
                n += 1
        prev_lo = lo
        prev_hi = n
    label = np.empty(n, np.int32)
    count = 0
    for i in range(n):
        r = _root(parent, i)
        if r == i:
            count += 1
            label[i] = count
        else:
            label[i] = label[r]  # r < i: already numbered
    stats = np.zeros((count + 1, 5), np.int32)
    sums = np.zeros((count + 1, 2), np.int64)
    for c in range(1, count + 1):
        stats[c, 0] = w
        stats[c, 1] = h
        stats[c, 2] = -1
        stats[c, 3] = -1
    for i in range(n):
        c = label[i]
        s, e, yy = start[i], stop[i], row[i]
        stats[c, 0] = min(stats[c, 0], s)
        stats[c, 1] = min(stats[c, 1], yy)
        stats[c, 2] = max(stats[c, 2], e - 1)
        stats[c, 3] = max(stats[c, 3], yy)
        stats[c, 4] += e - s
        sums[c, 0] += (np.int64(s) + e - 1) * (e - s) // 2
        sums[c, 1] += np.int64(yy) * (e - s)
    cents = np.zeros((count + 1, 2), np.float64)
    for c in range(1, count + 1):
        stats[c, 2] -= stats[c, 0] - 1
        stats[c, 3] -= stats[c, 1] - 1
        cents[c, 0] = sums[c, 0] / stats[c, 4]
        cents[c, 1] = sums[c, 1] / stats[c, 4]
    return stats, cents


def warm_up() -> None:
    """Compile every kernel (or load it from numba's cache) now."""
    mask_into(np.zeros(3, np.uint8), np.empty(1, np.uint8), 1.0, 1.0, 1.0, 0.0, False)
    one = np.zeros(1, np.int64)
    tree_leaves(np.zeros((1, 1)), one, one, np.full(1, np.inf), np.zeros(2, np.int64), 1, np.empty((1, 1), np.int64))
    f32, u8 = np.zeros(1, np.float32), np.zeros((1, 3), np.uint8)
    feature_sums(one, one, one, one, u8, u8, u8, f32, f32, f32, np.zeros(1), np.zeros(1), 0, 0, np.zeros((2, 21)))
    component_stats(np.zeros((1, 8), np.uint8), np.zeros((1, 1), np.uint64), np.ones(1, np.bool_))
