"""Accuracy on tea_shoot (item 7): the paper's rule, the rule refitted on the
paper's grid, and the colour-region model, each leave-one-camera-out (fit on
four cameras, evaluate on the fifth; nothing is tuned on the held-out
camera). Prints a markdown table of R_i / R_m / pixel IoU per held-out camera.

    /tmp/venv/bin/python benchmarks/vision_accuracy.py [--no-linear-refit] [--images-per-camera 2]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from teapluck.vision.cli import _box_pixels, sample_boxes
from teapluck.vision.dataset import default_root, instance_masks, load_dataset, read_image
from teapluck.vision.evaluate import evaluate
from teapluck.vision.fit import fit_grid
from teapluck.vision.model import LinearModel
from teapluck.vision.segment import LinearColorRule
from teapluck.vision.stage import VisionStage
from teapluck.vision.train import fit_colour_region


def refit_linear(items, per_cam: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    by = {}
    for it in items:
        by.setdefault(it.group, []).append(it)
    pt, pb = [], []
    for g, its in sorted(by.items()):
        for it in its[:: max(1, len(its) // per_cam)][:per_cam]:
            img = read_image(it.image_path)
            t = np.zeros(img.shape[:2], np.uint8)
            for s in instance_masks(it, img.shape[:2]):
                t |= s
            bt, bb = sample_boxes(img, t, rng)
            pt.append(_box_pixels(img, bt))
            pb.append(_box_pixels(img, bb))
    return fit_grid(np.vstack(pt), np.vstack(pb))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--no-linear-refit", action="store_true")
    ap.add_argument("--images-per-camera", type=int, default=2)
    ap.add_argument("--camera", action="append", help="only this held-out camera (repeatable)")
    a = ap.parse_args()
    root = default_root()
    if root is None:
        print("tea_shoot data set not found (set TEAPLUCK_TEA_SHOOT)")
        return
    ds = load_dataset(root)
    cams = sorted(ds.groups()) if not a.camera else a.camera
    rows = []
    for cam in cams:
        tr = [i for i in ds.items if i.group != cam]
        te = [i for i in ds.items if i.group == cam]
        res = {}
        res["paper rule"] = evaluate(VisionStage(LinearColorRule()), ds, te).total.summary()
        if not a.no_linear_refit:
            t0 = time.time()
            fr = refit_linear(tr, a.images_per_camera)
            res["refit rule"] = evaluate(VisionStage(LinearModel(LinearColorRule(*fr.best))), ds, te).total.summary()
            res["refit rule"]["note"] = (f"{fr.best} {'Eq.2 met' if fr.feasible else f'infeasible, e={fr.eps:.2f}'}"
                                         f" fit {time.time() - t0:.0f}s")
        t0 = time.time()
        m = fit_colour_region(tr)
        res["colour-region"] = {}
        res["colour-region"] = evaluate(VisionStage(m), ds, te).total.summary()
        res["colour-region"]["note"] = f"fit+eval {time.time() - t0:.0f}s, region_thr {m.region_thr}"
        for k, s in res.items():
            rows.append((cam, k, s))
            print(f"{cam:10s} {k:14s} R_i {s['R_i']:.3f} R_m {s['R_m']:.3f} IoU {s['pixel_iou']:.3f} {s.get('note', '')}",
                  flush=True)
    print("\n| held-out camera | model | shoots | R_i | R_m | pixel IoU |\n|---|---|---|---|---|---|")
    for cam, k, s in rows:
        print(f"| {cam} | {k} | {s['n_shoots']} | {100 * s['R_i']:.1f}% | {100 * s['R_m']:.1f}% | {s['pixel_iou']:.3f} |")
    for k in dict.fromkeys(r[1] for r in rows):
        sel = [r[2] for r in rows if r[1] == k]
        n = sum(s["n_shoots"] for s in sel)
        ri = sum(s["identified"] for s in sel) / n
        rm = sum(s["misidentified"] for s in sel) / n
        print(f"| all (pooled) | {k} | {n} | {100 * ri:.1f}% | {100 * rm:.1f}% | |")


if __name__ == "__main__":
    main()
