"""Which of the learned model's two maps limits it: each swapped for the labels' own.

For every tile the model's foreground and seed maps go through the run-time
post-processing (the model's own thresholds) and the one-to-one scoring four
ways: both as predicted; the foreground made from the labels with the
predicted seed map; the predicted foreground with the labels' seed map; and
both from the labels (the ceiling of ``seed_map_ceiling.py``). The map whose
swap gains most is the one to work on. Also prints the predicted
foreground's pixel precision, recall and IoU against the union of the
outlined shoots, at the network's output resolution.

With ``--learned-dir`` each fold model ``heldout-CAM.onnx`` (as made for
``vision_accuracy.py``) scores only its held-out camera, so the figures are
leave-one-camera-out ones; with ``--model`` one model scores every tile.

    python benchmarks/head_swap.py (--model FILE | --learned-dir DIR) [--every N] [--dataset DIR]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from seed_map_ceiling import KEYS, perfect_maps
from teapluck.vision.dataset import default_root, load_dataset
from teapluck.vision.evaluate import Counts, score_image
from teapluck.vision.learned.data import Tile, load_tiles
from teapluck.vision.learned.model import LearnedModel, LearnedModelError
from teapluck.vision.stage import VisionStage

VARIANTS = {  # name -> (foreground from the labels?, seed map from the labels?)
    "both predicted": (False, False),
    "labels' foreground": (True, False),
    "labels' seed map": (False, True),
    "both from labels": (True, True),
}


def swap_scores(model: LearnedModel, tiles: list[Tile], totals: dict[str, Counts], pixels: np.ndarray) -> None:
    """Add each variant's one-to-one counts over ``tiles`` to ``totals`` and the foreground's
    (true positive, predicted, labelled) pixel counts to ``pixels``."""
    seed_map = model.meta_.get("seed_map", "outline")
    fg_logit = np.log(model.post.fg / (1 - model.post.fg))
    for t in tiles:
        x, (sw, sh) = model.prepare(t.bgr)
        pred = np.asarray(model.run(x)).astype(np.float32)
        true = perfect_maps(t.bgr, t.labels, seed_map, model.scale)
        h, w = sh // 2, sw // 2
        fg_true = true[0, 0, :h, :w] > 0
        fg_pred = pred[0, 0, :h, :w] > fg_logit
        pixels += (np.sum(fg_true & fg_pred), np.sum(fg_pred), np.sum(fg_true))
        for name, (fg_lab, seed_lab) in VARIANTS.items():
            maps = np.stack([(true if fg_lab else pred)[0, 0], (true if seed_lab else pred)[0, 1]])[None]
            stage = VisionStage(LearnedModel(lambda _x, m=maps: m, model.scale, post=model.post, colour=model.colour))
            totals[name].add(score_image(stage.analyse(t.bgr), t.shoots))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", type=Path, help="one model, scored on every tile")
    src.add_argument("--learned-dir", type=Path, help="fold models heldout-CAM.onnx, each scored on camera CAM")
    ap.add_argument("--dataset", type=Path, default=default_root())
    ap.add_argument("--every", type=int, default=1, help="use every Nth tile of each camera (1: all)")
    a = ap.parse_args()
    if a.dataset is None or not a.dataset.is_dir():
        print("tea_shoot dataset not found (give --dataset or set TEAPLUCK_TEA_SHOOT)", file=sys.stderr)
        return 2
    items = load_dataset(a.dataset).items
    cameras = sorted({it.group for it in items})
    jobs = ([(a.learned_dir / f"heldout-{c}.onnx", c) for c in cameras] if a.learned_dir
            else [(a.model, c) for c in cameras])
    totals = {name: Counts() for name in VARIANTS}
    pixels = np.zeros(3)
    rows = []
    for path, cam in jobs:
        try:
            model = LearnedModel.from_file(path)
        except LearnedModelError as e:
            print(e, file=sys.stderr)
            return 2
        tiles = load_tiles([it for it in items if it.group == cam][:: a.every], keep_shoots=True)
        per = {name: Counts() for name in VARIANTS}
        px = np.zeros(3)
        swap_scores(model, tiles, per, px)
        for name in VARIANTS:
            totals[name].add(per[name])
        pixels += px
        rows.append((cam, per, px))
    print(f"{len(rows)} cameras" + (", each scored by the model that did not see it" if a.learned_dir else ""))
    print("| camera | maps | " + " | ".join(KEYS) + " | targets | shoots |")
    print("|---|---|" + "---|" * (len(KEYS) + 2))
    for cam, per, _ in rows + [("pooled", totals, pixels)]:
        for name, c in per.items():
            s = c.summary()
            print(f"| {cam} | {name} | " + " | ".join(f"{s[k]:.3f}" for k in KEYS)
                  + f" | {s['n_targets']} | {s['n_shoots']} |")
    print("| camera | foreground pixel P | R | IoU |")
    print("|---|---|---|---|")
    for cam, _, (tp, npred, nlab) in rows + [("pooled", None, pixels)]:
        print(f"| {cam} | {tp / max(npred, 1):.3f} | {tp / max(nlab, 1):.3f} | {tp / max(npred + nlab - tp, 1):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
