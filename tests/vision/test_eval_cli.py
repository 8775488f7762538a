import json
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from teapluck.drivers.scenes import Scene
from teapluck.vision.cli import main
from teapluck.vision.dataset import DatasetError, load_dataset
from teapluck.vision.model import LinearModel, ModelFileError, load_model, save_model
from teapluck.vision.segment import LinearColorRule
from teapluck.vision.stage import VisionStage


def make_pairs(tmp_path, n=3):
    rng = np.random.default_rng(7)
    for i in range(n):
        img, mask = Scene.random(rng, 320, 240, n=5).render()
        cv2.imwrite(str(tmp_path / f"cam{i % 2}_{i}.png"), img)
        cv2.imwrite(str(tmp_path / f"cam{i % 2}_{i}_mask.png"), mask)
    return tmp_path


def test_eval_json_on_synthetic_pairs(tmp_path, capsys):
    make_pairs(tmp_path)
    assert main(["eval", str(tmp_path), "--model", "linear", "--json", "--overlays", str(tmp_path / "ov")]) == 0
    d = json.loads(capsys.readouterr().out)
    keys = ("inst_recall_50", "inst_precision_50", "inst_f1_50", "inst_recall_25", "inst_precision_25",
            "pick_recall", "pick_precision", "mask_ap50", "R_i", "R_m", "n_shoots", "n_targets")
    for k in keys + ("pixel_precision", "pixel_recall", "pixel_iou", "n_images", "groups"):
        assert k in d
    for g in d["groups"].values():
        assert all(k in g for k in keys)
    assert d["n_images"] == 3 and set(d["groups"]) == {"cam0", "cam1"}
    assert d["R_i"] > 0.8 and d["R_m"] < 0.2
    assert len(list((tmp_path / "ov").glob("*.jpg"))) == 3
    assert 0 <= d["inst_recall_50"] <= d["inst_recall_25"] <= 1 and 0 <= d["mask_ap50"] <= 1
    assert main(["eval", str(tmp_path), "--model", "linear"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:6] == ["group", "images", "shoots", "targets", "R@.5", "P@.5"]
    assert "paper" in table[0] and any(ln.startswith("all ") for ln in table)


def test_bad_inputs(tmp_path, capsys):
    with pytest.raises(DatasetError, match="empty dataset"):
        load_dataset(tmp_path)
    (tmp_path / "images").mkdir()
    (tmp_path / "labels").mkdir()
    (tmp_path / "images" / "a.jpg").write_bytes(b"not an image")
    (tmp_path / "labels" / "a.txt").write_text("0 0.1 0.1 0.2 0.1 0.2 0.2\n")
    (tmp_path / "labels" / "orphan.txt").write_text("0 0.1 0.1 0.2 0.1 0.2 0.2\n")
    ds = load_dataset(tmp_path)
    assert any("label without its image" in w for w in ds.warnings)
    assert main(["eval", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "a.jpg: not a readable image" in err and len(err.splitlines()) == 1
    cv2.imwrite(str(tmp_path / "images" / "a.png"), np.zeros((8, 8), np.uint8))
    (tmp_path / "images" / "a.jpg").unlink()
    assert main(["eval", str(tmp_path)]) == 2
    assert "grayscale" in capsys.readouterr().err
    cv2.imwrite(str(tmp_path / "images" / "a.png"), np.zeros((8, 8, 4), np.uint8))
    assert main(["eval", str(tmp_path)]) == 2
    assert "4-channel" in capsys.readouterr().err
    cv2.imwrite(str(tmp_path / "images" / "a.png"), np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "labels" / "a.txt").write_text("0 0.1 0.1 5 5 0.2 0.2\n")
    assert main(["eval", str(tmp_path)]) == 2
    assert "a.txt:1: polygon far outside" in capsys.readouterr().err
    (tmp_path / "labels" / "a.txt").write_text("0 0.1 0.1 1.05 0.1 0.2 0.2\n")
    assert main(["eval", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_warnings"] >= 2


def test_model_file_roundtrip_and_config(tmp_path):
    p = tmp_path / "m.npz"
    save_model(LinearModel(LinearColorRule(0.5, 0.25, -1.0, 50.0)), p)
    m = load_model(p)
    assert m.rule == LinearColorRule(0.5, 0.25, -1.0, 50.0)
    vc = SimpleNamespace(model="file", model_file=str(p), x=0, y=0, z=0, t=0, min_area=40, max_area=10 ** 5)
    st = VisionStage.from_config(vc)
    assert st.rule == m.rule
    (tmp_path / "bad.npz").write_bytes(b"junk")
    with pytest.raises(ModelFileError, match="bad.npz"):
        load_model(tmp_path / "bad.npz")


def test_real_tiles_load_and_score(tea_shoot):
    from teapluck.vision.evaluate import evaluate
    ds = load_dataset(tea_shoot)
    assert len(ds.items) == 164 and len(ds.groups()) == 5 and not ds.warnings
    items = [g[0] for g in ds.groups().values()]  # one tile per camera: fast
    rep = evaluate(VisionStage(LinearColorRule()), ds, items, resize=0.5)
    d = rep.to_json()
    assert d["n_images"] == 5 and d["n_shoots"] > 0 and 0 <= d["R_i"] <= 1
