"""``teapluck-vision predict``: output format and bad input."""
import json

import cv2
import numpy as np

from teapluck.drivers.scenes import Scene
from teapluck.vision.cli import main


def make_images(d, n=2):
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(11)
    for i in range(n):
        img, _ = Scene.random(rng, 320, 240, n=5).render()
        cv2.imwrite(str(d / f"frame{i}.png"), img)
    return d


def test_predict_writes_uint16_labels_matching_the_json(tmp_path, capsys):
    src = make_images(tmp_path / "in")
    (src / "notes.txt").write_text("not an image")
    (src / "broken.jpg").write_bytes(b"\xff\xd8 truncated")
    out = tmp_path / "out"
    assert main(["predict", str(src), "--model", "linear", "--out", str(out), "--overlays", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["images"] == ["frame0", "frame1"] and rep["n_warnings"] == 2
    assert any("notes.txt" in w for w in rep["warnings"]) and any("broken.jpg" in w for w in rep["warnings"])
    total = 0
    for name in rep["images"]:
        lab = cv2.imread(str(out / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        assert lab.dtype == np.uint16 and lab.shape == (240, 320)
        targets = json.loads((out / f"{name}.json").read_text())["targets"]
        assert targets and set(np.unique(lab)) == set(range(len(targets) + 1))
        for k, t in enumerate(targets, 1):
            assert set(t) == {"box", "area", "centroid", "picking_point", "confidence"}
            ys, xs = np.nonzero(lab == k)
            x, y, w, h = t["box"]
            assert len(xs) == t["area"]
            assert (xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1) == (x, y, w, h)
            assert abs(xs.mean() - t["centroid"][0]) < 0.01 and abs(ys.mean() - t["centroid"][1]) < 0.01
        total += len(targets)
        assert (out / f"{name}_overlay.jpg").is_file()
    assert rep["n_targets"] == total


def test_predict_single_files_and_bad_out(tmp_path, capsys):
    src = make_images(tmp_path / "in", 1)
    out = tmp_path / "o2"
    assert main(["predict", str(src / "frame0.png"), "--model", "linear", "--out", str(out)]) == 0
    assert "1 images" in capsys.readouterr().out
    assert cv2.imread(str(out / "frame0.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    (tmp_path / "afile").write_text("x")
    assert main(["predict", str(src), "--out", str(tmp_path / "afile")]) == 2
    err = capsys.readouterr().err.strip()
    assert "afile: --out must be a folder" in err and len(err.splitlines()) == 1
    assert main(["predict", str(tmp_path / "nothere"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "nothere: no such file or folder" in err and len(err.splitlines()) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "a.txt").write_text("x")
    assert main(["predict", str(empty), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no image to predict on" in err and "a.txt" in err and len(err.splitlines()) == 1


def test_predict_runs_the_shipped_model_by_default(tea_shoot, tmp_path, capsys):
    """Without --model, predict runs the learned model (the runtime's default on
    real frames), which finds shoots on a real tile where the paper rule finds none."""
    tile = tea_shoot / "images" / "NODE1_2024_07_09-16_13_32_1000_0_2280_1280.jpg"
    assert main(["predict", str(tile), "--out", str(tmp_path / "a"), "--json"]) == 0
    learned = json.loads(capsys.readouterr().out)["n_targets"]
    assert main(["predict", str(tile), "--model", "linear", "--out", str(tmp_path / "b"), "--json"]) == 0
    linear = json.loads(capsys.readouterr().out)["n_targets"]
    assert learned >= 5 and linear == 0


def test_unknown_model_file_is_one_line(tmp_path, capsys):
    src = make_images(tmp_path / "in", 1)
    assert main(["predict", str(src), "--model", str(tmp_path / "nope.onnx"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope.onnx" in err[0]
