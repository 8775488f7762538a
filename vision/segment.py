"""Colour segmentation: the paper's linear rule (Eq. 1, fitted as Eq. 4).

A pixel is tender leaf when ``x*R + y*G + z*B >= T``; the paper's fitted
values are x=0.764, y=0.392, z=-1.157, T=90.3. Ties (score exactly T) are
tender: the rule is ``>=``. Frames are BGR uint8 (OpenCV's order) unless
``rgb=True``.

Exactness and speed
-------------------
:meth:`LinearColorRule.score_reference` (float64, evaluated as
``(x*R + y*G) + z*B``) defines the rule. :meth:`LinearColorRule.mask` must
equal it bit for bit, and run in well under 2 ms per 1080p frame. It has
two implementations:

* *One compiled pass* (:mod:`._kernel`, numba, the default): every pixel
  with the reference's own float64 arithmetic, so it is exact by
  construction; the frame is read once and the mask written once.
* *The OpenCV fixed-point path*, used when numba is not installed (a
  platform without its wheels) or inside :func:`without_compiled_kernels`,
  ~2x slower:

  1. *Decide almost every pixel with integer SIMD.* ``cv2.transform`` with a
     3x3(+offset) matrix runs OpenCV's fixed-point path and writes
     ``v = sat_u8(K*(score - T) + 128)`` (three identical rows: OpenCV's
     SIMD path is the 3-to-3-channel one; ``extractChannel`` then copies
     one out, ~20 % quicker than a ``cvtColor`` to grey). ``K`` is as large
     as the fixed-point path allows, so the band of undecided scores is
     narrow. The error ``|v - ideal|`` of this path is measured once per
     rule on a calibration image (random colours, all extremes, a width
     with a scalar tail) and must be <= 1; pixels with ``|v - 128| <= BAND``
     (2) are *undecided*; every other pixel is decided with a margin of at
     least one level.
  2. *Settle the undecided pixels exactly* with a 256x256 table, per (G, B),
     of the R interval that passes, built with the reference's own float64
     arithmetic.

  If calibration fails (a different OpenCV build), the rule uses the table
  for every pixel: slower, still exact.
"""
from __future__ import annotations

import threading
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Iterator

import cv2
import numpy as np

from teapluck.vocab.errors import DataError

PAPER_RULE = (0.764, 0.392, -1.157, 90.3)
BAND = 2  # undecided levels either side of 128 in the fixed-point score


class ImageFormatError(DataError, ValueError):
    """The frame is not an H x W x 3 uint8 image."""


def check_frame(img: Any, name: str = "frame") -> None:
    """Raise :class:`ImageFormatError` naming ``name`` unless ``img`` is H x W x 3 uint8."""
    if not isinstance(img, np.ndarray):
        raise ImageFormatError(f"{name}: expected a numpy array, got {type(img).__name__}")
    if img.dtype != np.uint8:
        raise ImageFormatError(f"{name}: expected dtype uint8, got {img.dtype}")
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        raise ImageFormatError(f"{name}: grayscale image (shape {img.shape}); need 3 colour channels")
    if img.ndim == 3 and img.shape[2] == 4:
        raise ImageFormatError(f"{name}: 4-channel image (shape {img.shape}); drop the alpha channel first")
    if img.ndim != 3 or img.shape[2] != 3:
        raise ImageFormatError(f"{name}: expected an H x W x 3 colour image, got shape {img.shape}")
    if img.shape[0] == 0 or img.shape[1] == 0:
        raise ImageFormatError(f"{name}: empty image (shape {img.shape})")


def naive_mask(img: np.ndarray, x: float, y: float, z: float, t: float, rgb: bool = False) -> np.ndarray:
    """The straightforward numpy float64 implementation (the speed baseline)."""
    f = img.astype(np.float64)
    r, g, b = (f[..., 0], f[..., 1], f[..., 2]) if rgb else (f[..., 2], f[..., 1], f[..., 0])
    return ((x * r + y * g + z * b) >= t).astype(np.uint8) * 255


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
        """0/255 mask of the float64 reference (``score >= T``)."""
        return (self.score_reference(img, rgb) >= self.t).astype(np.uint8) * 255

    def mask(self, img: np.ndarray, rgb: bool = False) -> np.ndarray:
        """Binary mask (0/255 uint8), exactly equal to :meth:`mask_reference`."""
        check_frame(img)
        kernels = compiled_kernels()
        if kernels is not None:
            out = np.empty(img.shape[:2], np.uint8)
            kernels.mask_into(np.ascontiguousarray(img).reshape(-1), out.reshape(-1),
                              float(self.x), float(self.y), float(self.z), float(self.t), bool(rgb))
            return out
        return self.mask_opencv(img, rgb)

    def mask_opencv(self, img: np.ndarray, rgb: bool = False) -> np.ndarray:
        """The OpenCV fixed-point path of :meth:`mask` (same result), used
        without the compiled kernels (no numba, or inside
        :func:`without_compiled_kernels`)."""
        check_frame(img)
        fast = _fast(self)
        if fast is None:
            return self.mask_table(img, rgb)
        mat = fast.mat_rgb if rgb else fast.mat_bgr
        v3, v, und = _scratch(img.shape[:2])
        cv2.transform(img, mat, dst=v3)
        cv2.extractChannel(v3, 0, dst=v)
        _, out = cv2.threshold(v, 128, 255, cv2.THRESH_BINARY)
        cv2.inRange(v, 128 - BAND, 128 + BAND, dst=und)
        pts = cv2.findNonZero(und)  # None when every pixel is decided (a frame usually has a few undecided)
        if pts is not None:
            pts = pts.reshape(-1, 2)
            xs, ys = pts[:, 0], pts[:, 1]
            px = img[ys, xs].astype(np.intp)
            if rgb:
                r, g, b = px[:, 0], px[:, 1], px[:, 2]
            else:
                b, g, r = px[:, 0], px[:, 1], px[:, 2]
            lo, hi = self._table()
            idx = (g << 8) | b
            out[ys, xs] = ((r >= lo[idx]) & (r <= hi[idx])).astype(np.uint8) * 255
        return out

    def mask_table(self, img: np.ndarray, rgb: bool = False) -> np.ndarray:
        """Exact mask from the (G, B) -> R-interval table alone (the slow,
        always-available path)."""
        check_frame(img)
        lo, hi = self._table()
        if rgb:
            r, g, b = img[..., 0], img[..., 1], img[..., 2]
        else:
            b, g, r = img[..., 0], img[..., 1], img[..., 2]
        idx = (g.astype(np.uint16) << 8) | b
        rr = r.astype(np.int16)
        return (((rr >= lo[idx]) & (rr <= hi[idx])).astype(np.uint8)) * 255

    def _table(self) -> tuple[np.ndarray, np.ndarray]:
        """Per (G, B), the interval [lo, hi] of R values that pass (lo = 256,
        hi = -1 when none does), from the reference's own float64
        arithmetic, 16 G values at a time (8 MB of scores rather than the
        whole 256^3 cube: a replay that needs one mask should not pay 200 MB)."""
        cached = _TABLES.get(self)
        if cached is not None:
            return cached
        v = np.arange(256, dtype=np.float64)
        xr = self.x * v[None, None, :]
        zb = self.z * v[None, :, None]
        lo = np.empty((256, 256), np.int16)
        hi = np.empty((256, 256), np.int16)
        for g0 in range(0, 256, 16):
            g = v[g0:g0 + 16, None, None]
            # score[g, b, r] in the reference's evaluation order: (x*r + y*g) + z*b
            ok = ((xr + self.y * g) + zb) >= self.t
            any_ok = ok.any(axis=2)
            lo[g0:g0 + 16] = np.where(any_ok, ok.argmax(axis=2), 256)
            hi[g0:g0 + 16] = np.where(any_ok, 255 - ok[:, :, ::-1].argmax(axis=2), -1)
        out = (lo.reshape(-1), hi.reshape(-1))
        _TABLES[self] = out
        return out


@dataclass(frozen=True)
class _Fast:
    mat_bgr: np.ndarray
    mat_rgb: np.ndarray
    k: float
    max_err: float


_TABLES: dict[LinearColorRule, tuple[np.ndarray, np.ndarray]] = {}
_LOCAL = threading.local()


def _scratch(hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-thread intermediate buffers for the last frame size: fresh 6 MB
    allocations cost page faults on every frame (about as much as the maths)."""
    buf = getattr(_LOCAL, "buf", None)
    if buf is None or buf[1].shape != hw:
        h, w = hw
        buf = (np.empty((h, w, 3), np.uint8), np.empty((h, w), np.uint8), np.empty((h, w), np.uint8))
        _LOCAL.buf = buf
    return buf


_FAST: dict[LinearColorRule, "_Fast | None"] = {}


_THREAD = threading.local()


@contextmanager
def without_compiled_kernels() -> Iterator[None]:
    """Within this block, on this thread only, the numpy/OpenCV paths run
    and numba is not loaded. For code that segments a handful of frames:
    numba's start-up (its import and loading the cached kernels) costs
    ~0.9 s of CPU, more than the compiled kernels save on a few frames --
    a replay's lazy masks, say. The results are the same either way."""
    before = getattr(_THREAD, "off", False)
    _THREAD.off = True
    try:
        yield
    finally:
        _THREAD.off = before


def compiled_kernels() -> Any:
    """The module of compiled kernels (:mod:`._kernel`), or ``None``: without
    numba, or inside :func:`without_compiled_kernels`."""
    if getattr(_THREAD, "off", False):
        return None
    return _load_kernels()


@lru_cache(maxsize=1)
def _load_kernels() -> Any:
    """:mod:`._kernel`, compiled, or ``None`` without numba. The first call
    in a process imports numba and loads the machine's cached compilations
    (compiling them once per machine, ~3 s):
    :class:`~teapluck.vision.stage.VisionStage` calls it when it is built,
    so no frame pays for it. Anything that stops numba here -- not
    installed, no writable cache directory, a CPU it cannot compile for --
    leaves the OpenCV path, which gives the same masks, only slower."""
    try:
        from teapluck.vision import _kernel

        _kernel.warm_up()
    except Exception:  # noqa: BLE001 - any failure means: use the numpy/OpenCV paths
        return None
    return _kernel


def _calibration_image() -> np.ndarray:
    """Random colours, every corner of the cube and its edges, width 259 so
    each row ends in a scalar tail after the SIMD blocks."""
    rng = np.random.default_rng(12345)
    h, w = 260, 259
    img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    v = np.array([0, 1, 2, 127, 128, 253, 254, 255], np.uint8)
    grid = np.stack(np.meshgrid(v, v, v, indexing="ij"), -1).reshape(-1, 3)
    img.reshape(-1, 3)[: len(grid)] = grid
    img.reshape(-1, 3)[-len(grid):] = grid
    return img


def _fast(rule: LinearColorRule) -> "_Fast | None":
    if rule in _FAST:
        return _FAST[rule]
    res = None
    coefs = np.array([rule.x, rule.y, rule.z], np.float64)
    if np.all(np.isfinite(coefs)) and np.isfinite(rule.t):
        cmax = float(np.abs(coefs).max())
        k = 31.0 / cmax if cmax > 0 else 64.0
        k = min(k, 64.0)
        if abs(128 - k * rule.t) >= 8000:  # the fixed-point path's offset limit
            k = 7800.0 / max(abs(rule.t), 1.0)
        calib = _calibration_image()
        for _ in range(4):
            res = _try_k(rule, k, calib)
            if res is not None:
                break
            k /= 2
    _FAST[rule] = res
    return res


def _try_k(rule: LinearColorRule, k: float, calib: np.ndarray) -> "_Fast | None":
    off = 128.0 - k * rule.t
    row_bgr = [k * rule.z, k * rule.y, k * rule.x, off]
    row_rgb = [k * rule.x, k * rule.y, k * rule.z, off]
    mat_bgr = np.array([row_bgr] * 3, np.float64)
    mat_rgb = np.array([row_rgb] * 3, np.float64)
    errs = []
    for mat, rgb in ((mat_bgr, False), (mat_rgb, True)):
        v = cv2.extractChannel(cv2.transform(calib, mat), 0).astype(np.float64)
        f = calib.astype(np.float64)
        r, g, b = (f[..., 0], f[..., 1], f[..., 2]) if rgb else (f[..., 2], f[..., 1], f[..., 0])
        ideal = k * ((rule.x * r + rule.y * g + rule.z * b) - rule.t) + 128.0
        sat = (ideal > 0.5) & (ideal < 254.5)  # away from saturation the error is the rounding error
        err = np.abs(v - ideal)[sat]
        e = float(err.max()) if err.size else 0.0
        # saturated pixels must land on the right side
        bad = ((ideal >= 254.5) & (v < 128 + BAND + 1)) | ((ideal <= 0.5) & (v > 128 - BAND - 1))
        if e > 1.0 or bad.any():
            return None
        errs.append(e)
    return _Fast(mat_bgr, mat_rgb, k, max(errs))
