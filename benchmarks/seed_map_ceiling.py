"""The most each seed map can give: perfect maps through the run-time post-processing.

For every tea_shoot tile, the network's two maps are made from the labels
themselves (the foreground, and the seed map of ``data.SEED_MAPS``) at the
network's output resolution (half of the model's 1/3 scale), and run through
:mod:`teapluck.vision.learned.post` and the one-to-one scoring exactly as a
model's maps would be. No network is involved, so what a map loses here,
through the resolution or through its seeds splitting or merging shoots, no
training can win back. Prints the pooled instance scores per seed map and
core threshold, and per camera at each map's best threshold.

    python benchmarks/seed_map_ceiling.py [--every N] [--dataset DIR]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from teapluck.vision.dataset import default_root, load_dataset
from teapluck.vision.evaluate import Counts, score_image
from teapluck.vision.learned.data import SEED_MAPS, load_tiles
from teapluck.vision.learned.model import LearnedModel, prepare
from teapluck.vision.learned.post import PostParams
from teapluck.vision.stage import VisionStage

SCALE = 1 / 3
CORES = (0.3, 0.4, 0.5, 0.6, 0.7)
KEYS = ("inst_f1_50", "inst_recall_50", "inst_precision_50", "inst_recall_25", "pick_recall", "pick_precision")


def logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, 0.01, 0.99)
    return np.log(p / (1 - p)).astype(np.float32)


def perfect_maps(bgr: np.ndarray, labels: np.ndarray, seed_map: str, scale: float = SCALE) -> np.ndarray:
    """1 x 2 x H/2 x W/2 logits of the padded network input, as a perfect network would give them."""
    x, (sw, sh) = prepare(bgr, scale)
    lab = cv2.resize(labels, (sw // 2, sh // 2), interpolation=cv2.INTER_NEAREST)
    fg, seed = SEED_MAPS[seed_map](lab)
    maps = np.full((1, 2, x.shape[2] // 2, x.shape[3] // 2), -10, np.float32)
    maps[0, 0, :lab.shape[0], :lab.shape[1]] = np.where(fg > 0, 10, -10)
    maps[0, 1, :lab.shape[0], :lab.shape[1]] = logit(seed)
    return maps


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, default=default_root())
    ap.add_argument("--every", type=int, default=1, help="use every Nth tile (1: all)")
    a = ap.parse_args()
    if a.dataset is None or not a.dataset.is_dir():
        print("tea_shoot dataset not found (give --dataset or set TEAPLUCK_TEA_SHOOT)", file=sys.stderr)
        return 2
    tiles = load_tiles(load_dataset(a.dataset).items[:: a.every], keep_shoots=True)
    print(f"{len(tiles)} tiles, {sum(len(t.shoots) for t in tiles)} shoots; perfect maps at 1/6 scale")
    print("| seed map | core | " + " | ".join(KEYS) + " |")
    print("|---|---|" + "---|" * len(KEYS))
    for name in SEED_MAPS:
        cache = [(t, perfect_maps(t.bgr, t.labels, name)) for t in tiles]
        best: tuple[float, float, dict[str, Counts]] = (-1.0, 0.0, {})
        for core in CORES:
            post = PostParams(fg=0.5, core=core, min_px=40)
            total, per = Counts(), {}
            for t, maps in cache:
                stage = VisionStage(LearnedModel(lambda _x, m=maps: m, SCALE, post=post))
                c = score_image(stage.analyse(t.bgr), t.shoots)
                total.add(c)
                per.setdefault(t.group, Counts()).add(c)
            s = total.summary()
            print(f"| {name} | {core:.1f} | " + " | ".join(f"{s[k]:.3f}" for k in KEYS) + " |")
            if s["inst_f1_50"] > best[0]:
                best = (s["inst_f1_50"], core, per)
        print(f"  {name} at core {best[1]:.1f}, F1@.5 per camera: "
              + ", ".join(f"{g} {c.summary()['inst_f1_50']:.3f}" for g, c in sorted(best[2].items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
