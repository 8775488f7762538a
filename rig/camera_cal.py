"""Camera-to-positioner calibration (``teapluck-rig calibrate-camera``).

The machine finds a picking point in camera pixels and sends the positioner
to millimetres through ``positioner.homography`` (a planar homography, valid
on the canopy's working plane). This module fits it from point pairs and
writes it to the configuration.

Where the pairs come from (headless, no GUI): put four or more fiducials
(e.g. drawing pins) on the working plane, move the finger's tip onto each and
note the positioner's mm; save one camera frame; ``--frame F --markers
out.png`` writes the frame with a labelled pixel grid so the fiducials'
pixel coordinates can be read off in any image viewer; type them into a CSV
``px_x,px_y,mm_x,mm_y``. After a fit, ``--markers`` also draws each pair
(numbered, green) and where the fit puts its mm (red), so a mistyped pair
stands out.

Why the checks: fewer than four pairs or collinear points define no
homography (:meth:`Homography.fit` refuses them); four pairs fit exactly, so
their error says nothing; a large reprojection error means a mistyped or
swapped pair, named by its row.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from teapluck.rig.link import RigError
from teapluck.runtime.config import Config
from teapluck.runtime.config_toml import update_config_file
from teapluck.runtime.geometry import CalibrationError, Homography

COLUMNS = ("px_x", "px_y", "mm_x", "mm_y")
MAX_RMS_MM = 2.0  # a fit worse than this is refused: the pairs do not describe one plane


@dataclass
class CameraCalibration:
    homography: Homography
    rms_mm: float
    pixels: np.ndarray
    mm: np.ndarray
    errors_mm: list[float]  # per pair: |H(px) - mm|
    labels: list[str]
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def read_pairs(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Pixel and mm points from a CSV with columns px_x,px_y,mm_x,mm_y (any
    other column, e.g. ``label``, is kept as the point's name). Raises
    :class:`RigError` naming the file, line and column."""
    p = Path(path)
    try:
        fh = open(p, newline="", encoding="utf-8")
    except OSError as e:
        raise RigError(f"--pairs {p}: cannot read: {e.strerror}") from e
    with fh:
        rows = list(csv.reader(line for line in fh if line.strip() and not line.lstrip().startswith("#")))
    if not rows:
        raise RigError(f"--pairs {p}: empty file; expected a header {','.join(COLUMNS)}")
    header = [h.strip().lower() for h in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise RigError(f"--pairs {p}: missing column(s) {', '.join(missing)}; the header must name "
                       f"{','.join(COLUMNS)} (got {','.join(header)})")
    idx = [header.index(c) for c in COLUMNS]
    lab = header.index("label") if "label" in header else None
    px, mm, labels = [], [], []
    for n, row in enumerate(rows[1:], start=2):
        vals = []
        for c, i in zip(COLUMNS, idx):
            text = row[i].strip() if i < len(row) else ""
            try:
                v = float(text)
            except ValueError:
                raise RigError(f"--pairs {p}: row {n}: {c} {text!r} is not a number") from None
            if not math.isfinite(v):
                raise RigError(f"--pairs {p}: row {n}: {c} {text!r} is not finite")
            vals.append(v)
        px.append(vals[:2])
        mm.append(vals[2:])
        labels.append(row[lab].strip() if lab is not None and lab < len(row) and row[lab].strip()
                      else str(len(labels) + 1))
    return np.array(px, dtype=float).reshape(-1, 2), np.array(mm, dtype=float).reshape(-1, 2), labels


def fit_camera(pixels: Sequence[Sequence[float]], mm: Sequence[Sequence[float]],
               labels: Sequence[str] | None = None, *, max_rms_mm: float = MAX_RMS_MM) -> CameraCalibration:
    """Fit the homography; raises :class:`RigError` for a degenerate set,
    returns a result with ``problems`` when the fit is too poor to keep."""
    px = np.asarray(pixels, dtype=float).reshape(-1, 2)
    dst = np.asarray(mm, dtype=float).reshape(-1, 2)
    names = list(labels) if labels is not None else [str(i + 1) for i in range(len(px))]
    try:
        hom, rms = Homography.fit(px, dst)
    except CalibrationError as e:
        raise RigError(f"cannot calibrate the camera: {e}") from e
    proj = np.array([hom.apply(*p) for p in px])
    errs = [float(v) for v in np.hypot(*(proj - dst).T)]
    res = CameraCalibration(hom, rms, px, dst, errs, names)
    if len(px) == 4:
        res.warnings.append("4 pairs fit exactly (the error is 0 whatever the points): use 6 or more, "
                            "spread over the working area, to see how good the fit is")
    if rms > max_rms_mm:
        worst = int(np.argmax(errs))
        res.problems.append(f"reprojection error {rms:.2f} mm RMS exceeds {max_rms_mm:g} mm; the worst pair is "
                            f"#{names[worst]} ({errs[worst]:.2f} mm off): a mistyped or swapped coordinate?")
    return res


def store_homography(cfg: Config, res: CameraCalibration, path: str | Path | None) -> Config:
    if not res.ok:
        raise RigError("refusing to store a rejected camera calibration: " + "; ".join(res.problems))
    cfg.positioner.homography = res.homography.to_list()
    if path is not None:  # only this key changes in the file: the user's comments and order stay
        update_config_file(path, {"positioner": {"homography": cfg.positioner.homography}})
    return cfg


def format_result(res: CameraCalibration) -> str:
    rows = [f"{'#':>4} {'px_x':>8} {'px_y':>8} {'mm_x':>8} {'mm_y':>8} {'fit_x':>8} {'fit_y':>8} {'err mm':>7}"]
    for name, p, m, e in zip(res.labels, res.pixels, res.mm, res.errors_mm):
        fx, fy = res.homography.apply(*p)
        rows.append(f"{name:>4} {p[0]:>8.1f} {p[1]:>8.1f} {m[0]:>8.2f} {m[1]:>8.2f} {fx:>8.2f} {fy:>8.2f} {e:>7.3f}")
    rows.append("")
    rows.append(f"RMS reprojection error {res.rms_mm:.3f} mm over {len(res.pixels)} pairs")
    rows.append("homography (pixels -> mm): " + str([[round(v, 6) for v in r] for r in res.homography.to_list()]))
    rows += [f"warning: {w}" for w in res.warnings]
    rows += [f"REJECTED: {p}" for p in res.problems]
    return "\n".join(rows)


def write_markers(frame: str | Path, out: str | Path, res: CameraCalibration | None = None,
                  grid_px: int = 50) -> tuple[int, int]:
    """Write ``frame`` with a labelled pixel grid (every ``grid_px``) to read
    fiducials' pixel coordinates off, and, with a fit, each pair numbered
    (green) and its fitted position (red). Returns the image size (w, h)."""
    import cv2

    img = cv2.imread(str(frame), cv2.IMREAD_COLOR)
    if img is None:
        raise RigError(f"--frame {frame}: cannot read it as an image (PNG, JPEG, ...)")
    h, w = img.shape[:2]
    grid = img.copy()
    for x in range(0, w, grid_px):
        cv2.line(grid, (x, 0), (x, h - 1), (255, 255, 0), 1)
    for y in range(0, h, grid_px):
        cv2.line(grid, (0, y), (w - 1, y), (255, 255, 0), 1)
    img = cv2.addWeighted(grid, 0.35, img, 0.65, 0)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for x in range(0, w, grid_px * 2):
        cv2.putText(img, str(x), (x + 2, 12), font, 0.35, (255, 255, 0), 1, cv2.LINE_AA)
    for y in range(grid_px * 2, h, grid_px * 2):
        cv2.putText(img, str(y), (2, y - 2), font, 0.35, (255, 255, 0), 1, cv2.LINE_AA)
    if res is not None:
        inv = np.linalg.inv(res.homography.matrix)
        for name, p, m in zip(res.labels, res.pixels, res.mm):
            c = (int(round(p[0])), int(round(p[1])))
            cv2.drawMarker(img, c, (0, 255, 0), cv2.MARKER_CROSS, 14, 2)
            cv2.putText(img, f"{name} ({m[0]:g},{m[1]:g})", (c[0] + 8, c[1] - 8), font, 0.45,
                        (0, 255, 0), 1, cv2.LINE_AA)
            v = inv @ np.array([m[0], m[1], 1.0])
            q = (int(round(v[0] / v[2])), int(round(v[1] / v[2])))
            cv2.circle(img, q, 5, (0, 0, 255), 1)
    if not cv2.imwrite(str(out), img):
        raise RigError(f"--markers {out}: cannot write the image (does the folder exist? is the "
                       f"extension .png or .jpg?)")
    return w, h
