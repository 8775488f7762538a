import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from teapluck.vision.segment import PAPER_RULE, ImageFormatError, LinearColorRule, naive_mask


def all_colours(width: int) -> np.ndarray:
    a = np.arange(2 ** 24, dtype=np.uint32)
    c = np.stack([(a >> 16) & 255, (a >> 8) & 255, a & 255], -1).astype(np.uint8)
    n = (len(c) // width) * width
    return c[:n].reshape(-1, width, 3)


@pytest.mark.parametrize("width", [4096, 4099])
def test_paper_rule_exact_on_every_colour(width):
    rule = LinearColorRule()
    img = all_colours(width)
    for i in range(0, img.shape[0], 700):
        part = img[i:i + 700]
        assert np.array_equal(rule.mask(part), rule.mask_reference(part))


def test_tie_is_tender():
    rule = LinearColorRule(1.0, 0.0, 0.0, 100.0)  # R >= 100
    img = np.array([[[0, 0, 99], [0, 0, 100], [0, 0, 101]]], np.uint8)  # BGR
    assert rule.mask(img).tolist() == [[0, 255, 255]]
    assert rule.mask(img[..., ::-1].copy(), rgb=True).tolist() == [[0, 255, 255]]


def test_frames_with_no_undecided_pixel():
    rule = LinearColorRule(*PAPER_RULE)
    for value in (0, 255):
        img = np.full((9, 13, 3), value, np.uint8)
        assert np.array_equal(rule.mask(img), rule.mask_reference(img))


coef = st.floats(-3, 3, allow_nan=False).map(lambda v: round(v, 3))


@settings(max_examples=25, deadline=None)
@given(x=coef, y=coef, z=coef, t=st.floats(-100, 300).map(lambda v: round(v, 2)),
       seed=st.integers(0, 2 ** 16), h=st.integers(1, 40), w=st.integers(1, 70), rgb=st.booleans())
def test_fast_equals_reference(x, y, z, t, seed, h, w, rgb):
    rule = LinearColorRule(x, y, z, t)
    img = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    assert np.array_equal(rule.mask(img, rgb), rule.mask_reference(img, rgb))
    assert np.array_equal(rule.mask(img, rgb), naive_mask(img, x, y, z, t, rgb))


@pytest.mark.parametrize("bad,msg", [
    (np.zeros((4, 4), np.uint8), "grayscale"),
    (np.zeros((4, 4, 4), np.uint8), "4-channel"),
    (np.zeros((4, 4, 3), np.float32), "dtype"),
    ([[1, 2, 3]], "numpy array"),
])
def test_bad_frames(bad, msg):
    with pytest.raises(ImageFormatError, match=msg):
        LinearColorRule().mask(bad)
