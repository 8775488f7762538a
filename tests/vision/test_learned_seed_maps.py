"""The seed maps the instance network learns, and what the run-time post-processing makes of them (no torch)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from teapluck.vision.learned.data import SEED_MAPS, centre_targets, distance_targets
from teapluck.vision.learned.post import PostParams, instances


def _lobed_shoot() -> np.ndarray:
    """One shoot as tea grows it: a bud and two leaves on one base, label 1."""
    lab = np.zeros((120, 120), np.int16)
    cv2.ellipse(lab, (60, 40), (9, 26), 0, 0, 360, 1, -1)  # the bud, upright
    cv2.ellipse(lab, (38, 70), (24, 11), 30, 0, 360, 1, -1)  # a leaf to the left
    cv2.ellipse(lab, (82, 70), (24, 11), -30, 0, 360, 1, -1)  # a leaf to the right
    cv2.rectangle(lab, (52, 60), (68, 80), 1, -1)  # the base they share
    return lab


def _arc_shoot() -> np.ndarray:
    """A shoot curled into a C, whose ends are close across the gap, label 1."""
    lab = np.zeros((120, 120), np.int16)
    cv2.ellipse(lab, (60, 60), (40, 40), 0, 40, 320, 1, 12)
    return lab


def _cores(seed: np.ndarray, lab: np.ndarray, thr: float) -> int:
    return cv2.connectedComponents(((seed >= thr) & (lab > 0)).astype(np.uint8), connectivity=8)[0] - 1


def _maps(fg: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Network-like maps at half the input: fg logit +-6, the seed map's logit."""
    d = np.clip(seed, 0.02, 0.98)
    return np.stack([np.where(fg > 0, 6.0, -6.0), np.log(d / (1 - d))]).astype(np.float32)


@pytest.mark.parametrize("make", [_lobed_shoot, _arc_shoot])
@pytest.mark.parametrize("thr", [0.3, 0.5, 0.7, 0.9])
def test_the_centre_map_gives_one_connected_core_per_shoot(make, thr: float) -> None:
    lab = make()
    fg, seed = centre_targets(lab)
    assert np.array_equal(fg, (lab > 0).astype(np.float32))
    assert _cores(seed, lab, thr) == 1


def test_the_outline_map_splits_a_lobed_shoot_which_the_centre_map_keeps_whole() -> None:
    lab = _lobed_shoot()
    found = {}
    for name, target in SEED_MAPS.items():
        fg, seed = target(lab)
        found[name] = int(instances(_maps(fg, seed), (240, 240), PostParams(fg=0.5, core=0.6, min_px=40))[0].max())
    assert found == {"outline": _cores(distance_targets(lab)[1], lab, 0.6), "centre": 1}
    assert found["outline"] >= 2  # a core, so an instance, per lobe


def test_each_shoot_peaks_once_at_one_and_falls_to_zero_at_its_far_end() -> None:
    lab = np.zeros((80, 160), np.int16)
    cv2.ellipse(lab, (50, 40), (30, 14), 0, 0, 360, 1, -1)
    cv2.ellipse(lab, (108, 40), (28, 14), 0, 0, 360, 2, -1)  # touches shoot 1
    fg, seed = centre_targets(lab)
    assert seed[lab == 0].max() == 0.0
    for k in (1, 2):
        v = seed[lab == k]
        assert v.min() == 0.0 and v.max() == 1.0 and int((v == 1.0).sum()) == 1
    # the touching shoots keep apart cores, and become two instances
    assert _cores(seed, lab, 0.5) == 2
    inst = instances(_maps(fg, seed), (320, 160), PostParams(fg=0.5, core=0.5, min_px=10))[0]
    assert inst.max() == 2
    up = cv2.resize(lab, (320, 160), interpolation=cv2.INTER_NEAREST)
    left, right = np.unique(inst[up == 1]), np.unique(inst[up == 2])
    assert len(left) == 1 and len(right) == 1 and left[0] != right[0]


def test_the_distance_is_along_the_shoot_not_across_its_gap() -> None:
    lab = _arc_shoot()
    _, seed = centre_targets(lab)
    ys, xs = np.nonzero(lab)
    ang = np.degrees(np.arctan2(ys - 60, xs - 60)) % 360
    # the arc runs 40..320 degrees; its centre is at 180, its two ends (either side of the gap) are the farthest
    mid = seed[ys[np.abs(ang - 180) < 5], xs[np.abs(ang - 180) < 5]].mean()
    ends = seed[ys[(ang < 50) | (ang > 310)], xs[(ang < 50) | (ang > 310)]].mean()
    assert mid > 0.9 and ends < 0.15


def test_a_piece_cut_off_from_its_shoot_gets_zero() -> None:
    lab = np.zeros((60, 100), np.int16)
    cv2.circle(lab, (30, 30), 15, 1, -1)
    lab[28:32, 80:84] = 1  # a speck of the same shoot, apart (as a stem is, downsampled)
    _, seed = centre_targets(lab)
    assert seed[28:32, 80:84].max() == 0.0 and seed[lab == 1].max() == 1.0


@pytest.mark.parametrize("name", list(SEED_MAPS))
def test_a_training_sample_carries_the_seed_map_it_is_asked_for(name: str) -> None:
    from teapluck.vision.learned.data import Tile, sample
    lab = np.zeros((240, 240), np.int16)
    lab[:120, :120] = cv2.resize(_lobed_shoot(), (120, 120), interpolation=cv2.INTER_NEAREST)
    lab[130:, 130:] = 2 * cv2.resize(_arc_shoot(), (110, 110), interpolation=cv2.INTER_NEAREST)
    tile = Tile("t", "g", np.full((240, 240, 3), 128, np.uint8), lab, [])
    _, fg, seed, _ = sample(tile, np.random.default_rng(0), 1.0, 240, None, seed_map=name)
    half = cv2.resize(lab, (120, 120), interpolation=cv2.INTER_NEAREST)  # the crop is the tile, targets at half
    assert np.array_equal(seed, SEED_MAPS[name](half)[1]) and np.array_equal(fg, (half > 0).astype(np.float32))
