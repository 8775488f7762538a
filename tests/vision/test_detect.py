import numpy as np

from teapluck.drivers.scenes import Scene
from teapluck.vision.detect import find_targets
from teapluck.vision.segment import LinearColorRule
from teapluck.vision.stage import VisionStage


def test_blob_targets_and_order():
    m = np.zeros((100, 100), np.uint8)
    m[60:80, 10:20] = 255
    m[10:30, 50:60] = 255
    m[5, 5] = 255  # speckle: opened away
    ts = find_targets(m, min_area=20, pick="axis")
    assert [t.box for t in ts] == [(50, 10, 10, 20), (10, 60, 10, 20)]
    t = ts[0]
    assert t.area == 196  # the 3x3 elliptic opening trims the four corners and abs(t.centroid[0] - 54.5) < 1e-6
    assert t.picking_point[1] > 29 and abs(t.picking_point[0] - 54.5) < 1e-6  # below, on the axis
    assert 0 < t.confidence <= 1
    assert find_targets(m, min_area=20, pick="axis") == ts
    below = find_targets(m, min_area=20)
    assert below[0].picking_point == (54.5, 31.0)  # centroid column, 2 px below the lowest row  # deterministic


def test_synthetic_scene_picking_points():
    rng = np.random.default_rng(3)
    sc = Scene.random(rng, 640, 480, n=8)
    img, gt = sc.render()
    ts = VisionStage(LinearColorRule(), pick="axis")(img)
    assert len(ts) >= 6
    for s in sc.shoots:
        near = [t for t in ts if abs(t.centroid[0] - s.x) < s.size and abs(t.centroid[1] - s.y) < s.size]
        if near:
            px, py = near[0].picking_point
            assert abs(px - s.pick[0]) < 0.6 * s.size and abs(py - s.pick[1]) < 0.6 * s.size


def _ref_stats(m01):
    import cv2
    return cv2.connectedComponentsWithStats(m01, connectivity=8, ltype=cv2.CV_32S)


def test_fast_components_equal_opencv_reference():
    from teapluck.vision.detect import components, full_labels
    rng = np.random.default_rng(5)
    for k in range(30):
        h, w = int(rng.integers(1, 90)), int(rng.integers(1, 90))
        m = (rng.random((h, w)) < rng.uniform(0.01, 0.6)).astype(np.uint8)
        if k % 3 == 0:
            m[: int(rng.integers(0, h + 1))] = 0
            m[:, : int(rng.integers(0, w + 1))] = 0
        n, lab, st, ce = _ref_stats(m)
        flab, off, fst, fce = components(m)
        assert len(fst) == n
        if n > 1:
            assert np.array_equal(fst[1:], st[1:]) and np.array_equal(fce[1:], ce[1:])
            assert np.array_equal(full_labels(flab, off, m.shape), lab)


def test_banded_stats_equal_opencv_reference():
    """The stats-only path labels tiles separately; with empty row and
    column gaps of every width (odd and even, below and above the tile gap)
    and odd image sizes it must still give exactly OpenCV's stats."""
    from teapluck.vision.detect import components
    rng = np.random.default_rng(7)
    for k in range(60):
        h, w = int(rng.integers(1, 160)), int(rng.integers(1, 120))
        m = (rng.random((h, w)) < rng.uniform(0.005, 0.4)).astype(np.uint8)
        for _ in range(int(rng.integers(0, 5))):  # empty row gaps
            a = int(rng.integers(0, h))
            m[a:a + int(rng.integers(1, 30))] = 0
        if k % 4 == 0:
            m *= 255  # 0/255 masks are accepted as they are
        for _ in range(int(rng.integers(0, 4))):  # empty column gaps
            a = int(rng.integers(0, w))
            m[:, a:a + int(rng.integers(1, 30))] = 0
        n, _, st, ce = _ref_stats(m)
        _, _, fst, fce = components(m, labels=False)
        assert len(fst) == n
        # the same rows (tiles number their components apart, so sort both)
        ref = sorted(zip(map(tuple, st[1:].tolist()), map(tuple, ce[1:].tolist())))
        got = sorted(zip(map(tuple, fst[1:].tolist()), map(tuple, fce[1:].tolist())))
        assert got == ref


def test_find_targets_fast_path_equals_analysis():
    rng = np.random.default_rng(11)
    img, _ = Scene.random(rng, 640, 480, n=10).render()
    for pick in ("below", "axis"):
        st = VisionStage(LinearColorRule(), pick=pick)
        assert st(img) == st.analyse(img).targets


def test_compiled_stats_equal_opencv_reference():
    """The compiled run-based labelling (the stats-only path with numba) and
    the tiles (without) both give OpenCV's rows: random masks of every
    density, widths that are and are not multiples of 8 (the word skip),
    runs that touch only diagonally, empty rows, 0/1 and 0/255, views."""
    import pytest

    from teapluck.vision.detect import components
    from teapluck.vision.segment import compiled_kernels, without_compiled_kernels
    if compiled_kernels() is None:
        pytest.skip("numba is not installed: the tiles path is the only one")
    rng = np.random.default_rng(13)
    cases = [np.eye(9, dtype=np.uint8)[::-1], np.eye(16, dtype=np.uint8), np.ones((3, 8), np.uint8),
             np.zeros((5, 16), np.uint8), np.zeros((0, 8), np.uint8), np.ones((1, 1), np.uint8)]
    for k in range(150):
        h, w = int(rng.integers(1, 70)), int(rng.choice([int(rng.integers(1, 70)), 8 * int(rng.integers(1, 9))]))
        m = (rng.random((h, w)) < rng.uniform(0.01, 0.9)).astype(np.uint8)
        m[rng.random(h) < 0.2] = 0
        cases.append(m * 255 if k % 3 == 0 else m)
    big = np.zeros((60, 80), np.uint8)
    big[::2, ::2] = 1  # worst case for the run arrays: every other pixel of every other row
    cases += [big, big[:, 3:], np.ascontiguousarray(big.T)]

    def rows(st, ce):
        return sorted(zip(map(tuple, st[1:].tolist()), map(tuple, ce[1:].tolist())))

    for m in cases:
        n, _, st, ce = _ref_stats(m) if m.size else (1, None, np.zeros((1, 5), np.int32), np.zeros((1, 2)))
        _, _, fst, fce = components(m, labels=False)
        with without_compiled_kernels():
            _, _, tst, tce = components(m, labels=False)
        assert len(fst) == n and rows(fst, fce) == rows(st, ce) == rows(tst, tce)
        assert fst.dtype == np.int32 and fce.dtype == np.float64
