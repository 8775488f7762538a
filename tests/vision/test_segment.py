import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from teapluck.vision.segment import PAPER_RULE, ImageFormatError, LinearColorRule, compiled_kernels, naive_mask


@pytest.fixture(params=["compiled", "opencv"])
def mask_of(request):
    """Both implementations of ``LinearColorRule.mask``: the compiled pass
    (the default) and the OpenCV path used without numba."""
    if request.param == "compiled":
        if compiled_kernels() is None:
            pytest.skip("numba is not installed: only the OpenCV path exists here")
        return lambda rule, img, rgb=False: rule.mask(img, rgb)
    return lambda rule, img, rgb=False: rule.mask_opencv(img, rgb)


def all_colours(width: int) -> np.ndarray:
    a = np.arange(2 ** 24, dtype=np.uint32)
    c = np.stack([(a >> 16) & 255, (a >> 8) & 255, a & 255], -1).astype(np.uint8)
    n = (len(c) // width) * width
    return c[:n].reshape(-1, width, 3)


@pytest.mark.parametrize("width", [4096, 4099])
def test_paper_rule_exact_on_every_colour(width, mask_of):
    rule = LinearColorRule()
    img = all_colours(width)
    for i in range(0, img.shape[0], 700):
        part = img[i:i + 700]
        assert np.array_equal(mask_of(rule, part), rule.mask_reference(part))


@pytest.mark.parametrize("rule", [(0.1, 0.2, 0.3, 51.0), (1.0, 1.0, 1.0, 382.5), (-3.0, 3.0, 0.05, 127.5)])
def test_rules_with_rounding_ties_exact_on_every_colour(rule):
    """Rules whose float64 scores land on or next to T for many colours
    (0.1*R + 0.2*G + 0.3*B is 51 in exact arithmetic for many, not in
    float64): any reordering or fused multiply-add would show here. Both
    implementations against one reference."""
    r = LinearColorRule(*rule)
    img = all_colours(4096)
    for rgb in (False, True):
        ref = r.mask_reference(img, rgb)
        assert np.array_equal(r.mask_opencv(img, rgb), ref)
        if compiled_kernels() is not None:
            assert np.array_equal(r.mask(img, rgb), ref)


def test_tie_is_tender(mask_of):
    rule = LinearColorRule(1.0, 0.0, 0.0, 100.0)  # R >= 100
    img = np.array([[[0, 0, 99], [0, 0, 100], [0, 0, 101]]], np.uint8)  # BGR
    assert mask_of(rule, img).tolist() == [[0, 255, 255]]
    assert mask_of(rule, img[..., ::-1].copy(), True).tolist() == [[0, 255, 255]]


def test_integer_parameters_and_views(mask_of):
    """Integer parameters, and frames that are views (a crop, a channel
    flip), give the same mask as the reference."""
    rule = LinearColorRule(1, 0, 0, 100)
    img = np.random.default_rng(3).integers(0, 256, (30, 40, 3), dtype=np.uint8)
    for view in (img[5:20, 7:33], img[:, ::-1], img[..., ::-1]):
        assert np.array_equal(mask_of(rule, view), rule.mask_reference(view))


def test_frames_with_no_undecided_pixel(mask_of):
    rule = LinearColorRule(*PAPER_RULE)
    for value in (0, 255):
        img = np.full((9, 13, 3), value, np.uint8)
        assert np.array_equal(mask_of(rule, img), rule.mask_reference(img))


coef = st.floats(-3, 3, allow_nan=False).map(lambda v: round(v, 3))


@settings(max_examples=25, deadline=None)
@given(x=coef, y=coef, z=coef, t=st.floats(-100, 300).map(lambda v: round(v, 2)),
       seed=st.integers(0, 2 ** 16), h=st.integers(1, 40), w=st.integers(1, 70), rgb=st.booleans())
def test_fast_equals_reference(x, y, z, t, seed, h, w, rgb):
    rule = LinearColorRule(x, y, z, t)
    img = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    ref = rule.mask_reference(img, rgb)
    assert np.array_equal(ref, naive_mask(img, x, y, z, t, rgb))
    assert np.array_equal(rule.mask_opencv(img, rgb), ref)
    assert np.array_equal(rule.mask(img, rgb), ref)


@pytest.mark.parametrize("bad,msg", [
    (np.zeros((4, 4), np.uint8), "grayscale"),
    (np.zeros((4, 4, 4), np.uint8), "4-channel"),
    (np.zeros((4, 4, 3), np.float32), "dtype"),
    ([[1, 2, 3]], "numpy array"),
])
def test_bad_frames(bad, msg, mask_of):
    with pytest.raises(ImageFormatError, match=msg):
        mask_of(LinearColorRule(), bad)


def test_without_numba_mask_uses_the_opencv_path(monkeypatch):
    from teapluck.vision import segment

    calls = []
    monkeypatch.setattr(segment, "compiled_kernels", lambda: None)
    real = LinearColorRule.mask_opencv
    monkeypatch.setattr(LinearColorRule, "mask_opencv", lambda self, img, rgb=False: calls.append(1) or real(self, img, rgb))
    rule = LinearColorRule()
    img = np.random.default_rng(5).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    assert np.array_equal(rule.mask(img), rule.mask_reference(img)) and calls == [1]


def test_without_compiled_kernels_is_scoped_to_the_block_and_thread():
    import threading

    from teapluck.vision.segment import without_compiled_kernels

    available = compiled_kernels() is not None
    seen = []
    with without_compiled_kernels():
        assert compiled_kernels() is None
        t = threading.Thread(target=lambda: seen.append(compiled_kernels() is not None))
        t.start()
        t.join()
        rule = LinearColorRule()
        img = np.random.default_rng(9).integers(0, 256, (12, 17, 3), dtype=np.uint8)
        assert np.array_equal(rule.mask(img), rule.mask_reference(img))
    assert seen == [available]  # another thread is not affected
    assert (compiled_kernels() is not None) == available
