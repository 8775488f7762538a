"""Camera calibration from a CSV of point pairs; degenerate and mistyped sets
are refused with a clear message; the marker image is written headless."""
from __future__ import annotations

import io

import cv2
import numpy as np
import pytest

from teapluck.rig import cli
from teapluck.rig.camera_cal import fit_camera, read_pairs
from teapluck.rig.link import RigError
from teapluck.runtime.config import load_config

TRUE_H = np.array([[0.24, 0.01, -20.0], [-0.008, 0.26, -5.0], [1e-5, 2e-5, 1.0]])


def _project(px):
    v = TRUE_H @ np.array([px[0], px[1], 1.0])
    return v[0] / v[2], v[1] / v[2]


def _write(path, pixels, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    rows = ["px_x,px_y,mm_x,mm_y,label"]
    for i, p in enumerate(pixels):
        x, y = _project(p)
        x, y = x + rng.normal(0, noise), y + rng.normal(0, noise)
        rows.append(f"{p[0]},{p[1]},{x:.4f},{y:.4f},P{i + 1}")
    path.write_text("\n".join(rows) + "\n")
    return path


GRID = [(x, y) for x in (60, 320, 580) for y in (50, 240, 430)]


def test_fit_from_csv_writes_config(tmp_path):
    pairs = _write(tmp_path / "pairs.csv", GRID, noise=0.05)
    cfg_path = tmp_path / "teapluck.toml"
    out = io.StringIO()
    assert cli.main(["calibrate-camera", "--pairs", str(pairs), "--config", str(cfg_path)], stdout=out) == 0
    text = out.getvalue()
    assert "RMS reprojection error" in text and "P9" in text
    h = np.array(load_config(cfg_path).positioner.homography)
    h /= h[2, 2]
    for p in [(100, 100), (500, 400)]:
        v = h @ np.array([p[0], p[1], 1.0])
        assert np.allclose(v[:2] / v[2], _project(p), atol=0.2)
    px, mm, labels = read_pairs(pairs)
    res = fit_camera(px, mm, labels)
    assert res.ok and res.rms_mm < 0.15 and len(res.errors_mm) == 9


def test_degenerate_sets_are_refused(tmp_path, capsys):
    line = _write(tmp_path / "line.csv", [(10 * i, 20 * i) for i in range(6)])
    assert cli.main(["calibrate-camera", "--pairs", str(line), "--config", str(tmp_path / "c.toml")]) == 2
    err = capsys.readouterr().err
    assert "collinear" in err and "spread over the working area" in err
    three = _write(tmp_path / "three.csv", GRID[:3])
    assert cli.main(["calibrate-camera", "--pairs", str(three)]) == 2
    assert "at least 4 point pairs, got 3" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("px_x,px_y,mm_x\n1,2,3\n")
    assert cli.main(["calibrate-camera", "--pairs", str(bad)]) == 2
    assert "missing column(s) mm_y" in capsys.readouterr().err
    bad.write_text("px_x,px_y,mm_x,mm_y\n1,2,3,four\n")
    with pytest.raises(RigError, match="row 2: mm_y 'four' is not a number"):
        read_pairs(bad)
    assert not (tmp_path / "c.toml").exists()


def test_mistyped_pair_rejected_and_markers(tmp_path):
    pairs = _write(tmp_path / "pairs.csv", GRID)
    rows = pairs.read_text().splitlines()
    f = rows[5].split(",")
    f[2] = f"{float(f[2]) + 20:.4f}"  # a digit mistyped on one row: 20 mm off
    rows[5] = ",".join(f)
    pairs.write_text("\n".join(rows) + "\n")
    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), np.full((480, 640, 3), 90, np.uint8))
    out = io.StringIO()
    code = cli.main(["calibrate-camera", "--pairs", str(pairs), "--frame", str(frame),
                     "--markers", str(tmp_path / "m.png"), "--config", str(tmp_path / "c.toml")], stdout=out)
    assert code == 1 and "worst pair is #P5" in out.getvalue()
    img = cv2.imread(str(tmp_path / "m.png"))
    assert img.shape == (480, 640, 3) and (img != 90).any()
    assert not (tmp_path / "c.toml").exists()
    assert cli.main(["calibrate-camera", "--frame", str(frame), "--markers", str(tmp_path / "g.png")]) == 0
    assert cli.main(["calibrate-camera", "--frame", str(tmp_path / "nope.png"),
                     "--markers", str(tmp_path / "g.png")]) == 2
