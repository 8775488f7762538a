"""The post-processing threshold search, on maps made from known shoots (no torch)."""
from __future__ import annotations

import cv2
import numpy as np

from teapluck.vision.learned.data import distance_targets
from teapluck.vision.learned.model import LearnedModel
from teapluck.vision.learned.post import PostParams
from teapluck.vision.learned.tune import grid, objective, tune


def _scene() -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """A 256 x 256 frame with two touching shoots and a small one, its masks, and the label image."""
    lab = np.zeros((256, 256), np.int16)
    cv2.ellipse(lab, (80, 100), (30, 14), 0, 0, 360, 1, -1)
    cv2.ellipse(lab, (138, 100), (28, 14), 0, 0, 360, 2, -1)  # touches shoot 1 at x ~ 110
    cv2.ellipse(lab, (190, 200), (8, 5), 0, 0, 360, 3, -1)  # ~125 px: dropped by min_px 160
    frame = np.full((256, 256, 3), 60, np.uint8)
    frame[lab > 0] = (40, 200, 90)
    return frame, [(lab == k).astype(np.uint8) for k in (1, 2, 3)], lab


def _maps_of(lab: np.ndarray) -> np.ndarray:
    """Network-like maps at half the input: fg logit +-6, the distance fraction's logit."""
    half = cv2.resize(lab, (lab.shape[1] // 2, lab.shape[0] // 2), interpolation=cv2.INTER_NEAREST)
    fg, dt = distance_targets(half)
    d = np.clip(dt, 0.02, 0.98)
    return np.stack([np.where(fg > 0, 6.0, -6.0), np.log(d / (1 - d))])[None].astype(np.float32)


def test_the_search_picks_thresholds_that_find_every_known_shoot() -> None:
    frame, shoots, lab = _scene()
    maps = _maps_of(lab)
    best, rows = tune(LearnedModel(lambda x: maps, 1.0), [(frame, shoots)])
    assert len(rows) == len(grid())
    assert rows[0]["inst_f1_50"] == 1.0 and rows[0]["pick_recall"] == 1.0
    assert best == PostParams(fg=rows[0]["fg"], core=rows[0]["core"], min_px=rows[0]["min_px"])
    assert [r["score"] for r in rows] == sorted((r["score"] for r in rows), reverse=True)
    # the candidates that drop the small shoot score lower
    big = [r for r in rows if r["min_px"] > 130]
    assert big and all(r["inst_recall_50"] < 1.0 for r in big)


def test_ties_keep_the_earlier_candidate() -> None:
    frame, shoots, lab = _scene()
    maps = _maps_of(lab)
    cands = [PostParams(fg=0.5, core=0.5, min_px=20), PostParams(fg=0.4, core=0.5, min_px=20)]
    best, rows = tune(LearnedModel(lambda x: maps, 1.0), [(frame, shoots)], cands)
    assert best == cands[0] and rows[0]["score"] == rows[1]["score"]


def test_objective_is_the_mean_of_instance_and_pick_f1() -> None:
    s = {"inst_f1_50": 0.4, "pick_recall": 0.5, "pick_precision": 0.5}
    assert objective(s) == 0.45
    assert objective({"inst_f1_50": 0.0, "pick_recall": 0.0, "pick_precision": 0.0}) == 0.0
