import numpy as np
import pytest

from teapluck.drivers.scenes import Scene
from teapluck.vision.regionfeat import TreeEnsemble


def test_tree_ensemble_equals_sklearn():
    sk = pytest.importorskip("sklearn.ensemble")
    rng = np.random.default_rng(0)
    X = rng.normal(size=(800, 5))
    y = (X[:, 0] + X[:, 1] ** 2 + rng.normal(size=800)) > 1
    m = sk.HistGradientBoostingClassifier(max_iter=30, max_leaf_nodes=15, random_state=0).fit(X, y)
    t = TreeEnsemble.from_sklearn(m)
    assert np.allclose(t.proba(X), m.predict_proba(X)[:, 1], atol=1e-12)
    t2 = TreeEnsemble.from_arrays(t.arrays())
    assert np.array_equal(t2.proba(X), t.proba(X))


def test_compiled_tree_descent_equals_numpy():
    """The compiled descent reaches the same leaf as the numpy path for
    every row and tree, NaN and infinities included (NaN goes right)."""
    from teapluck.vision.segment import compiled_kernels

    sk = pytest.importorskip("sklearn.ensemble")
    if compiled_kernels() is None:
        pytest.skip("numba is not installed: only the numpy descent exists here")
    rng = np.random.default_rng(1)
    X = rng.normal(size=(600, 6))
    y = (X[:, 0] - X[:, 2] ** 2 + rng.normal(size=600)) > 0
    t = TreeEnsemble.from_sklearn(sk.HistGradientBoostingClassifier(max_iter=40, max_leaf_nodes=15,
                                                                    random_state=0).fit(X, y))
    Xt = rng.normal(size=(300, 6))
    Xt[rng.random(Xt.shape) < 0.05] = np.nan
    Xt[rng.random(Xt.shape) < 0.02] = np.inf
    Xt[rng.random(Xt.shape) < 0.02] = -np.inf
    assert np.array_equal(t.leaves(Xt), t.leaves_numpy(Xt))
    assert np.array_equal(t.leaves(Xt[:0]), t.leaves_numpy(Xt[:0]))
    one = TreeEnsemble(np.array([-1]), np.zeros(1), np.zeros(1, np.int64), np.zeros(1, np.int64), np.array([0.5]),
                       np.array([0]), 0.0)  # a single leaf
    assert np.array_equal(one.leaves(Xt[:5, :1]), np.zeros((5, 1), np.int64))


def test_compiled_feature_sums_equal_the_numpy_path_to_the_bit():
    """The compiled per-region sums give the same features as the numpy
    path (``np.bincount`` over per-pixel arrays), to the last bit: random
    normalised frames, LLR maps with values at and around the 1 and 2
    counting levels, crops away from the origin and at the frame's edges."""
    from teapluck.vision.detect import components
    from teapluck.vision.regionfeat import region_features
    from teapluck.vision.segment import compiled_kernels, without_compiled_kernels

    if compiled_kernels() is None:
        pytest.skip("numba is not installed: only the numpy path exists here")
    rng = np.random.default_rng(2)
    for k in range(12):
        h, w = int(rng.integers(20, 120)), int(rng.integers(20, 160))
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        llr = (rng.normal(size=(h, w)) * 10.0 ** rng.integers(-3, 2)).astype(np.float32)
        llr[rng.random((h, w)) < 0.1] = rng.choice([1.0, 2.0, np.nextafter(np.float32(1), np.float32(0))])
        m = (rng.random((h, w)) < rng.uniform(0.05, 0.6)).astype(np.uint8)
        if k % 2:
            m[: h // 3] = 0
            m[:, : w // 4] = 0
        lab, off, stats, cents = components(m)
        if len(stats) < 2:
            continue
        args = (img, llr, lab.astype(np.int32), off, stats[1:], cents[1:])
        got = region_features(*args)
        with without_compiled_kernels():
            want = region_features(*args)
        assert got.shape == want.shape and np.array_equal(got, want, equal_nan=True)


def test_colour_region_fit_save_load_detect(tmp_path):
    pytest.importorskip("sklearn")
    import cv2
    from teapluck.vision.dataset import load_dataset
    from teapluck.vision.evaluate import evaluate
    from teapluck.vision.model import load_model, save_model
    from teapluck.vision.stage import VisionStage
    from teapluck.vision.train import fit_colour_region
    rng = np.random.default_rng(7)
    for i in range(12):  # four per camera: a nested fold (two cameras) has enough to set a real threshold
        img, mask = Scene.random(rng, 320, 240, n=6).render()
        col = [int(v) for v in np.median(img[mask > 0], axis=0)]
        for _ in range(4):  # unlabelled tender-coloured distractors: false candidates
            c = (int(rng.integers(10, 310)), int(rng.integers(10, 230)))
            if not mask[max(0, c[1] - 12):c[1] + 12, max(0, c[0] - 12):c[0] + 12].any():
                cv2.circle(img, c, 6, col, -1)
        cv2.imwrite(str(tmp_path / f"cam{i % 3}_{i}.png"), img)
        cv2.imwrite(str(tmp_path / f"cam{i % 3}_{i}_mask.png"), mask)
    ds = load_dataset(tmp_path)
    msgs: list[str] = []
    m = fit_colour_region(ds.items, min_area=20, scale=2, progress=msgs.append)
    assert 0.1 < m.region_thr < 0.95, msgs  # chosen on the nested folds, not a degenerate edge of the grid
    assert len(m.trees.roots) <= 200  # three members (one per camera left out) of 66 trees: one model's run time
    save_model(m, tmp_path / "cr.npz")
    m2 = load_model(tmp_path / "cr.npz")
    st = VisionStage(m2, min_area=20)
    rep = evaluate(st, ds).total.summary()
    assert rep["R_i"] > 0.7 and rep["R_m"] < 0.5
    img, _ = Scene.random(np.random.default_rng(1), 320, 240, n=6).render()
    assert st(img) == st.analyse(img).targets == VisionStage(m, min_area=20).analyse(img).targets


def test_zoomed_training_frames_are_the_tiles_resized_with_their_shoots(tmp_path):
    """Each tile is loaded at every zoom: the working frame is that of the
    resized tile, and every shoot keeps a working mask that overlaps it."""
    import cv2
    from teapluck.vision.dataset import load_dataset
    from teapluck.vision.model import BINS, ColourRegionModel
    from teapluck.vision.train import _load, _stub
    img, mask = Scene.random(np.random.default_rng(5), 480, 360, n=5).render()
    cv2.imwrite(str(tmp_path / "cam0_0.png"), img)
    cv2.imwrite(str(tmp_path / "cam0_0_mask.png"), mask)
    ds = load_dataset(tmp_path)
    proto = ColourRegionModel(np.zeros((BINS,) * 3, np.float32), _stub(), 0.0, 0.5, 6, 1)
    frames = _load(ds.items, proto, (0.5, 1.0, 2.0))
    assert [f.zoom for f in frames] == [0.5, 1.0, 2.0]
    assert [f.small.shape[:2] for f in frames] == [(30, 40), (60, 80), (120, 160)]
    assert np.array_equal(frames[1].small, proto.downscale(img))
    n_shoots = len(frames[1].shoots)
    assert n_shoots >= 3 and all(len(f.shoots) == n_shoots for f in frames)
    for f in frames:  # the tender fraction lies where the shoot masks are
        inside = np.logical_or.reduce([s > 0 for s in f.shoots])
        assert f.frac[~inside].max() == 0 and f.frac[inside].mean() > 0.3
    # a larger zoom: shoots cover more working pixels, in proportion to the area
    areas = [sum(int(s.sum()) for s in f.shoots) for f in frames]
    assert areas[0] < areas[1] < areas[2] and 2.5 < areas[2] / areas[1] < 5.5


def test_fit_refuses_bad_zooms_and_cli_names_the_option(tmp_path, capsys):
    pytest.importorskip("sklearn")
    from teapluck.vision.cli import main
    from teapluck.vision.train import fit_colour_region
    with pytest.raises(ValueError, match="zooms must be between 0.1 and 10"):
        fit_colour_region([object()], zooms=(0.0,))  # checked before any image is read
    out = str(tmp_path / "m.npz")
    for bad, why in [("0.7,x", "need factors separated by commas"), ("0.7,,1.4", "need factors separated by commas"),
                     ("0.05", "zooms must be between 0.1 and 10"), ("nan", "zooms must be between 0.1 and 10")]:
        with pytest.raises(SystemExit):
            main(["fit", str(tmp_path), "--kind", "colour-region", "--out", out, "--zooms", bad])
        assert f"--zooms: '{bad}': {why}" in capsys.readouterr().err


def test_tree_ensemble_mean_of_members_averages_their_logits():
    pytest.importorskip("sklearn")
    from sklearn.ensemble import HistGradientBoostingClassifier
    from teapluck.vision.regionfeat import TreeEnsemble
    rng = np.random.default_rng(3)
    X = rng.normal(size=(400, 5))
    y = (X[:, 0] + 0.5 * X[:, 1] ** 2 + rng.normal(scale=0.5, size=400)) > 0.5
    members = [TreeEnsemble.from_sklearn(HistGradientBoostingClassifier(max_iter=20 + 10 * k, max_depth=4,
                                                                        random_state=k).fit(X[k::2], y[k::2]))
               for k in range(2)] + [TreeEnsemble.from_sklearn(HistGradientBoostingClassifier(max_iter=5).fit(X, y))]
    mean = TreeEnsemble.mean_of(members)
    Xt = rng.normal(size=(300, 5))
    want = np.mean([m.raw(Xt) for m in members], axis=0)
    assert np.allclose(mean.raw(Xt), want, rtol=0, atol=1e-12)
    assert np.allclose(mean.proba(Xt), 1 / (1 + np.exp(-want)))
    assert len(mean.roots) == sum(len(m.roots) for m in members)
    again = TreeEnsemble.from_arrays(mean.arrays())  # a model file holds it as one ensemble
    assert np.array_equal(again.raw(Xt), mean.raw(Xt))
    with pytest.raises(ValueError):
        TreeEnsemble.mean_of([])


@pytest.mark.parametrize("version", [2, 3, 4])
def test_old_colour_region_file_is_refused_clearly(tmp_path, version):
    import json
    from teapluck.vision.model import ModelFileError, load_model
    p = tmp_path / "old.npz"
    meta = {"format": "teapluck-vision-model", "version": version, "kind": "colour-region", "pixel_thr": 128}
    with open(p, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), table=np.zeros((32, 32, 32), np.uint8))
    with pytest.raises(ModelFileError, match=rf"old\.npz: colour-region model version {version} .*refit.*version 5"):
        load_model(p)


def test_colour_normalisation_makes_a_colour_cast_vanish():
    from teapluck.vision.model import NORM_LEVEL, channel_medians, normalise_colours
    rng = np.random.default_rng(3)
    img = rng.integers(40, 200, (90, 120, 3), dtype=np.uint8)
    med = channel_medians(img)
    flat = img.reshape(-1, 3)
    for c in range(3):  # lower median, exactly
        assert med[c] == np.sort(flat[:, c])[(len(flat) + 1) // 2 - 1]
    cast = np.clip(img.astype(np.float64) * [0.6, 1.0, 1.3], 0, 255).round().astype(np.uint8)
    a, b = normalise_colours(img).astype(int), normalise_colours(cast).astype(int)
    assert np.all(np.abs(channel_medians(normalise_colours(img)) - NORM_LEVEL) <= 2)
    assert np.median(np.abs(a - b)) <= 1
    assert normalise_colours(img, "none") is img


def test_region_features_are_frame_filtering_on_the_crop_and_targets_fast_path():
    """Features computed on the crop+margin equal those of whole-frame filtering;
    ``targets`` (no label image) equals ``analyse().targets`` at scale 6."""
    import cv2
    from teapluck.vision.model import ColourRegionModel
    from teapluck.vision.regionfeat import FEATURES, region_features
    from teapluck.vision.stage import VisionStage
    rng = np.random.default_rng(5)
    img, _ = Scene.random(rng, 640, 480, n=8).render()
    t = rng.normal(0, 2, (32, 32, 32)).astype(np.float32)
    m = ColourRegionModel(t, TreeEnsemble(np.array([0, -1, -1]), np.array([0.0, 0, 0]), np.array([1, 0, 0]),
                                          np.array([2, 0, 0]), np.array([0.0, -1.0, 1.0]), np.array([0]), 0.0),
                          scale=6, blur=1)
    small, raw, klab, off, st, ce, feats = m.candidates(img, 40, 200_000)
    assert feats.shape == (len(st), len(FEATURES)) and np.isfinite(feats).all()
    # same regions, but passed as a frame-sized label image: same features
    full = np.zeros(small.shape[:2], np.int32)
    x0, y0 = off
    full[y0:y0 + klab.shape[0], x0:x0 + klab.shape[1]] = klab
    assert np.allclose(region_features(small, raw, full, (0, 0), st, ce), feats)
    # strong-pixel features: share and count of region pixels with unsmoothed LLR >= 1 and >= 2
    rl = raw[y0:y0 + klab.shape[0], x0:x0 + klab.shape[1]]
    for k in range(len(st)):
        v = rl[klab == k + 1]
        assert feats[k, FEATURES.index("frac_llr1")] == pytest.approx(np.mean(v >= 1.0))
        assert feats[k, FEATURES.index("log_n_llr2")] == pytest.approx(np.log1p(np.sum(v >= 2.0)))
    st6 = VisionStage(m)
    for pick in ("below", "axis"):
        st6.pick = pick
        assert st6(img) == st6.analyse(img).targets
    an = st6.analyse(img)
    assert an.labels.shape == img.shape[:2] and all(t.area % 36 == 0 for t in an.targets)
    assert cv2.countNonZero(an.mask) == int(np.count_nonzero(an.labels))


def test_float_table_lookup_is_exact_and_large_components_split():
    from teapluck.vision.model import ColourRegionModel
    rng = np.random.default_rng(0)
    t = rng.normal(0, 5, (32, 32, 32)).astype(np.float32)
    stub = TreeEnsemble(np.array([-1]), np.zeros(1), np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1),
                        np.zeros(1, np.int64), 0.0)
    m = ColourRegionModel(t, stub, scale=1, blur=5, norm="none")
    img = rng.integers(0, 256, (60, 70, 3), dtype=np.uint8)
    ref = m.table[img[..., 0] >> 3, img[..., 1] >> 3, img[..., 2] >> 3]
    assert np.array_equal(m.llr_raw(img), ref) and np.abs(m.table - t).max() <= 1 / 512
    # two strong blobs joined by a weakly positive bridge: one component at LLR >= 0, two after the split
    t2 = np.full((32, 32, 32), -5.0, np.float32)
    t2[0, 31, 0] = 4.0  # strong green (B, G, R) = (0, 255, 0)
    t2[0, 16, 0] = 0.3  # weak green
    img = np.zeros((40, 100, 3), np.uint8)
    img[10:30, 10:40] = (0, 255, 0)
    img[10:30, 60:90] = (0, 255, 0)
    img[15:25, 40:60] = (0, 128, 0)
    m2 = ColourRegionModel(t2, stub, scale=1, blur=5, split_levels=(), norm="none")
    assert len(m2.candidates(img, 20, 900)[4]) == 0  # one 1400 px component, over max_area
    m3 = ColourRegionModel(t2, stub, scale=1, blur=5, norm="none")
    assert len(m3.candidates(img, 20, 900)[4]) == 2


def test_region_weights_count_the_shoots_a_candidate_overlaps():
    from teapluck.vision.train import _Cand, _weights
    c = _Cand(np.zeros((3, 1)), np.array([True, False, True]),
              [np.array([0]), np.array([0, 2]), np.array([], np.int64)], "g")
    e = _Cand(np.zeros((2, 1)), np.array([False, False]), [np.array([], np.int64)], "g")
    assert _weights([c, e]).tolist() == [2.0, 1.0, 1.0, 1.0, 1.0]
