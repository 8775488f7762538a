"""Instance scores on small hand-made cases (matching, picks, AP50)."""
import numpy as np
import pytest

from teapluck.vision.evaluate import Counts, score_image
from teapluck.vision.instances import (
    average_precision,
    greedy_match,
    match_iou,
    overlap_table,
    target_index_image,
)
from teapluck.vision.stage import Analysis
from teapluck.vocab.targets import Target

H = W = 100


def square(x, y, w, h=None):
    m = np.zeros((H, W), np.uint8)
    m[y:y + (h or w), x:x + w] = 1
    return m


def analysis(masks, conf=None, picks=None, label_base=7):
    """An Analysis whose k-th target is masks[k] (labels numbered apart, as tiles do)."""
    lab = np.zeros((H, W), np.int32)
    targets, tl = [], []
    for k, m in enumerate(masks):
        lab[m > 0] = label_base + 3 * k
        ys, xs = np.nonzero(m)
        c = (float(xs.mean()), float(ys.mean()))
        pp = picks[k] if picks is not None else c
        targets.append(Target((int(xs.min()), int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1), len(xs), c,
                              pp, conf[k] if conf is not None else 0.5))
        tl.append(label_base + 3 * k)
    return Analysis((lab > 0).astype(np.uint8) * 255, lab, [], tuple(targets), tuple(tl))


def scores(an, shoots):
    c = Counts()
    c.add(score_image(an, shoots))
    return c.summary()


SHOOTS = [square(10, 10, 12), square(50, 20, 15), square(20, 60, 10, 20)]


def test_exact_copy_scores_one_everywhere():
    s = scores(analysis(SHOOTS, conf=[0.2, 0.9, 0.5]), SHOOTS)
    for k in ("inst_recall_50", "inst_precision_50", "inst_f1_50", "inst_recall_25", "inst_precision_25",
              "pick_recall", "pick_precision", "mask_ap50", "R_i", "pixel_iou"):
        assert s[k] == pytest.approx(1.0), k
    assert s["R_m"] == 0 and s["n_shoots"] == 3 and s["n_targets"] == 3


def test_two_shoots_under_one_blob():
    shoots = [square(10, 10, 10), square(22, 10, 10)]
    blob = square(10, 10, 22, 10)  # covers both and the gap between
    s = scores(analysis([blob]), shoots)
    assert s["inst_recall_50"] == 0.0 and s["inst_recall_25"] == 0.5  # IoU 100/220 each: one at .25, none at .5
    assert s["R_i"] == 1.0  # the paper's rule calls both identified
    # even a blob of exactly the two shoots (IoU 0.5 with each) can match only one of them
    s = scores(analysis([np.maximum(*shoots)]), shoots)
    assert s["inst_recall_50"] == 0.5 and s["inst_precision_50"] == 1.0


def test_empty_prediction_and_empty_labels():
    s = scores(analysis([]), SHOOTS)
    assert all(s[k] == 0 for k in ("inst_recall_50", "inst_precision_50", "inst_f1_50", "pick_recall",
                                   "pick_precision", "mask_ap50", "R_i", "R_m"))
    assert s["n_targets"] == 0 and s["n_shoots"] == 3
    s = scores(analysis([square(0, 0, 5)]), [])
    assert s["n_shoots"] == 0 and s["inst_precision_50"] == 0 and s["mask_ap50"] == 0
    assert scores(analysis([]), [])["inst_f1_50"] == 0


def test_full_frame_blob_scores_about_zero():
    shoots = [square(5 + 20 * i, 5 + 20 * j, 8) for i in range(4) for j in range(4)]
    s = scores(analysis([np.ones((H, W), np.uint8)], conf=[1.0]), shoots)
    assert s["inst_recall_50"] == 0 and s["inst_recall_25"] == 0 and s["mask_ap50"] == 0
    assert s["pick_recall"] <= 1 / 16 and s["R_i"] == 1.0


def test_picking_point_inside_and_just_outside_the_limit():
    shoot = square(40, 40, 20)  # area 400: limit 0.35 * 20 = 7 px from the outline (pixel centres 40..59)
    for pp, hit in (((50.0, 50.0), True), ((50.0, 59 + 6.9), True), ((50.0, 59 + 7.2), False),
                    ((59 + 5.0, 59 + 4.0), True), ((59 + 5.0, 59 + 5.0), False), ((30.0, 50.0), False)):
        s = scores(analysis([shoot], picks=[pp]), [shoot])
        assert s["pick_recall"] == (1.0 if hit else 0.0), pp
        assert s["inst_recall_50"] == 1.0  # the mask matched either way


def test_picks_are_one_to_one():
    shoots = [square(10, 10, 10), square(40, 10, 10)]
    t = [square(10, 10, 10), square(12, 12, 5)]
    s = scores(analysis(t, picks=[(15.0, 15.0), (14.0, 14.0)]), shoots)  # both points in shoot 0
    assert s["pick_recall"] == 0.5 and s["pick_precision"] == 0.5


def test_greedy_order_highest_iou_first_each_used_once():
    iou = np.array([[0.8, 0.6],
                    [0.7, 0.0]])
    assert match_iou(iou, 0.5) == [(0, 0)]  # greedy, not the maximum matching (0,1)+(1,0)
    assert match_iou(iou, 0.9) == []
    tie = np.array([[0.6, 0.6], [0.6, 0.6]])
    assert greedy_match(tie, tie > 0) == [(0, 0), (1, 1)]
    # the same case from pixels: shoot 0 is 10x10, target 0 covers it and part of shoot 1
    shoots = [square(10, 10, 10), square(20, 10, 6, 10)]
    t0 = square(10, 10, 16, 10)  # IoU 100/160 with shoot 0, 60/160 with shoot 1
    t1 = square(20, 10, 6, 10)  # an exact copy of shoot 1
    s = scores(analysis([t0, t1]), shoots)
    assert s["inst_recall_50"] == 1.0 and s["inst_recall_25"] == 1.0


def test_overlap_table_is_exact_with_overlapping_outlines():
    rng = np.random.default_rng(3)
    shoots = [square(int(x), int(y), int(w)) for x, y, w in rng.integers(0, 60, (6, 3)) + [0, 0, 5]]
    lab = rng.integers(0, 5, (H, W)).astype(np.int32) * 5  # labels 0, 5, 10, 15, 20
    tidx = target_index_image(lab, (10, 5, 20, 15))
    tab = overlap_table(tidx, 4, shoots)
    want = np.array([[np.count_nonzero((tidx == k + 1) & (s > 0)) for s in shoots] for k in range(4)])
    assert (tab.inter == want).all()
    assert (tab.shoot_area == [s.sum() for s in shoots]).all()
    assert (tab.target_area == [np.count_nonzero(tidx == k + 1) for k in range(4)]).all()


def test_ap50_ranked_by_confidence_by_hand():
    # confidences 0.9 TP, 0.8 FP, 0.7 TP, 0.6 FP against 3 shoots:
    # recall 1/3 1/3 2/3 2/3, precision 1 .5 .667 .5 -> envelope 1 .667 .667 .5;
    # recall points 0..0.33 read 1 (34 points), 0.34..0.66 read 2/3 (33), 0.67..1 read 0 (34)
    want = (34 + 33 * 2 / 3) / 101
    assert average_precision(np.array([0.7, 0.9, 0.6, 0.8]), np.array([1, 1, 0, 0], bool), 3) == pytest.approx(want)
    # the same from masks, pooled over two images
    a = [square(10, 10, 10), square(40, 40, 10)]
    b = [square(10, 10, 10)]
    ca = score_image(analysis([a[0], square(70, 70, 10)], conf=[0.9, 0.8]), a)
    cb = score_image(analysis([b[0], square(70, 10, 10)], conf=[0.7, 0.6]), b)
    tot = Counts()
    tot.add(ca)
    tot.add(cb)
    assert tot.summary()["mask_ap50"] == pytest.approx(want)
    assert tot.summary()["inst_recall_50"] == pytest.approx(2 / 3)
    # ranking matters: the false positives first gives less
    cc = score_image(analysis([b[0], square(70, 10, 10)], conf=[0.1, 0.95]), b)
    tot2 = Counts()
    tot2.add(ca)
    tot2.add(cc)
    assert tot2.summary()["mask_ap50"] < want


def test_label_pixels_of_no_target_do_not_count():
    """The paper rule's label image also numbers components below min_area;
    they are no targets, so they identify no shoot (R_i counted them)."""
    shoots = [square(10, 10, 10), square(50, 50, 10)]
    an = analysis([shoots[0]])
    an.labels[55, 55] = 99  # a speck that is no target, inside shoot 1
    s = scores(an, shoots)
    assert s["R_i"] == 0.5 and s["R_m"] == 0.0 and s["n_targets"] == 1
    assert s["pixel_precision"] == 1.0 and s["inst_recall_50"] == 0.5


def test_overlay_marks_matched_and_missed_shoots():
    from teapluck.vision.evaluate import match_analysis
    from teapluck.vision.overlay import GREEN, RED, draw_overlay, target_colour

    img = np.full((H, W, 3), 90, np.uint8)

    def has(pic, colour):
        return bool((np.abs(pic.astype(int) - colour).max(axis=2) < 40).any())

    an = analysis(SHOOTS)
    pic = draw_overlay(img, an, SHOOTS, match_analysis(an, SHOOTS))
    assert pic.shape == img.shape and has(pic, GREEN) and not has(pic, RED)
    pic = draw_overlay(img, analysis([]), SHOOTS)
    assert has(pic, RED) and not has(pic, GREEN)
    assert len({target_colour(k) for k in range(12)}) == 12
    assert draw_overlay(img, analysis(SHOOTS), []).shape == img.shape  # no labels: predict's overlays
