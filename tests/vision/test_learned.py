"""The learned shoot-instance model on its run-time path (onnxruntime, no torch):
the shipped model on real tiles, the post-processing, the bad model files."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from teapluck.vision.cli import main as vision_main
from teapluck.vision.learned.model import (GAIN_LIMITS, LearnedModel, LearnedModelError, colour_gains, default_path,
                                           prepare)
from teapluck.vision.learned.post import PostParams, instances, targets_of
from teapluck.vision.model import ModelFileError, load_model
from teapluck.vision.stage import VisionStage

DATA = Path(__file__).parent / "data"
F1_FLOOR = 0.20  # the shipped model on one tile per camera (tiles it was trained on): a regression floor


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, 1e-4, 1 - 1e-4)
    return np.log(p / (1 - p)).astype(np.float32)


def _maps(fg: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Network-like maps (at half resolution) from full-resolution fg/dt."""
    return np.stack([_logit(fg[::2, ::2]), _logit(dt[::2, ::2])])


def test_touching_shoots_become_two_instances_with_picks_at_their_stem_ends() -> None:
    h, w = 80, 80
    fg = np.zeros((h, w), np.float32)
    dt = np.zeros((h, w), np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    for cx in (30, 44):  # two upright ellipses that touch at x = 37
        e = ((xx - cx) / 7.0) ** 2 + ((yy - 40) / 20.0) ** 2
        inside = e <= 1
        fg[inside] = 0.95
        dt[inside] = np.maximum(dt[inside], (1 - np.sqrt(e[inside])))
    lab, prob = instances(_maps(fg, dt), (w, h), PostParams())
    assert lab.max() == 2  # one merged blob would be one instance
    ts, labs = targets_of(lab, prob, 1.0, 1, 10 ** 6)
    assert len(ts) == 2 and sorted(labs) == [1, 2]
    for t in ts:
        x, y = t.picking_point
        assert y > 52 and abs(x - t.centroid[0]) < 3  # the lower end of the upright main axis
        assert 0.9 < t.confidence <= 1.0


def test_nothing_found_on_an_empty_map() -> None:
    lab, prob = instances(np.full((2, 20, 20), -8.0, np.float32), (40, 40))
    assert lab.max() == 0 and targets_of(lab, prob, 3.0, 1, 10 ** 6) == ([], [])


def test_prepare_pads_to_a_multiple_of_32() -> None:
    x, size = prepare(np.full((1080, 1920, 3), 255, np.uint8), 1 / 3)
    assert x.shape == (1, 3, 384, 640) and size == (640, 360)
    assert x[0, :, :360, :640].min() == 1.0 and x[0, :, 360:].max() == 0.0


def test_median_colour_normalisation_moves_each_channel_median_to_one_half() -> None:
    rng = np.random.default_rng(3)
    frame = np.empty((300, 470, 3), np.uint8)
    for c, (lo, hi) in enumerate([(20, 120), (60, 200), (100, 180)]):  # a blue-green cast, B G R
        frame[:, :, c] = rng.integers(lo, hi, frame.shape[:2])
    x, (w, h) = prepare(frame, 1.0, "median")
    med = np.median(x[0, :, :h, :w].reshape(3, -1), axis=1)
    assert np.allclose(med, 0.5, atol=0.004)
    plain, _ = prepare(frame, 1.0)
    assert np.allclose(plain[0, :, :h, :w], frame[:, :, ::-1].transpose(2, 0, 1) / 255, atol=1e-6)
    assert x[0, :, h:].max() == 0.0 and x[0, :, :, w:].max() == 0.0  # the padding stays black


def test_colour_gains_are_bounded_on_black_and_white_frames() -> None:
    assert np.allclose(colour_gains(np.zeros((8, 8, 3), np.uint8)), GAIN_LIMITS[1])
    assert np.allclose(colour_gains(np.full((8, 8, 3), 255, np.uint8)), 0.5 / (255.5 / 255), atol=1e-6)


@pytest.mark.parametrize("name,what", [
    ("no_meta.onnx", "not a teapluck shoot-instance model"),
    ("bad_colour.onnx", "metadata colour 'sepia'"),
    ("version99.onnx", "model version 99"),
    ("grey_input.onnx", "needs one float input N x 3 x H x W"),
])
def test_bad_onnx_files_say_what_is_wrong(name: str, what: str) -> None:
    with pytest.raises(LearnedModelError, match=what) as e:
        LearnedModel.from_file(DATA / name)
    assert name in str(e.value) and "\n" not in str(e.value)


def test_not_onnx_truncated_and_empty_files(tmp_path: Path) -> None:
    text = tmp_path / "notes.onnx"
    text.write_text("this is not a model\n")
    whole = (DATA / "tiny_valid.onnx").read_bytes()
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(whole[: len(whole) // 2])
    empty = tmp_path / "empty.onnx"
    empty.write_bytes(b"")
    for p, what in ((text, "not a readable ONNX model"), (cut, "not a readable ONNX model"), (empty, "empty file")):
        with pytest.raises(ModelFileError, match=what) as e:
            load_model(p)  # the loader behind --model FILE and vision.model = "file"
        assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_cli_names_the_bad_model_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    img = tmp_path / "f.png"
    import cv2
    cv2.imwrite(str(img), np.zeros((64, 64, 3), np.uint8))
    assert vision_main(["segment", str(img), "--out", str(tmp_path / "m.png"), "--model", str(DATA / "no_meta.onnx")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no_meta.onnx" in err


def test_a_users_onnx_file_loads_through_vision_model_file() -> None:
    vc = SimpleNamespace(model="file", model_file=str(DATA / "tiny_valid.onnx"), min_area=1, max_area=10 ** 6)
    st = VisionStage.from_config(vc)
    assert isinstance(st.model, LearnedModel) and len(st.model.sha256) == 64
    an = st.analyse(np.zeros((64, 96, 3), np.uint8))
    assert an.labels.shape == (64, 96) and an.labels.dtype == np.int32


needs_default = pytest.mark.skipif(not default_path().is_file(), reason=f"{default_path()} not built")


@needs_default
def test_default_model_is_small_and_selectable() -> None:
    assert default_path().stat().st_size < 4_000_000
    st = VisionStage.from_config(SimpleNamespace(model="default", min_area=40, max_area=200_000))
    assert st.model.name == "default" and st.model.meta()["trained_on"] == ["014", "153", "227", "NODE1", "PDS232054"]


@needs_default
def test_shipped_model_on_dev_tiles_one_per_camera(tea_shoot: Path) -> None:
    from teapluck.vision.dataset import load_dataset
    from teapluck.vision.evaluate import evaluate

    ds = load_dataset(tea_shoot)
    items = [its[len(its) // 2] for _, its in sorted(ds.groups().items())]
    st = VisionStage.from_config(SimpleNamespace(model="default", min_area=40, max_area=200_000))
    rep = evaluate(st, ds, items).to_json()
    assert rep["inst_f1_50"] >= F1_FLOOR, rep
    assert rep["n_targets"] < 3 * rep["n_shoots"]  # not a spray of fragments
    # the runtime's fast path and the analysis agree exactly
    from teapluck.vision.dataset import read_image
    img = read_image(items[0].image_path)
    assert st(img) == st.analyse(img).targets
    an = st.analyse(img)
    assert set(np.unique(an.labels)) - {0} == set(an.target_labels)
