"""Pick precision of the targets the runtime takes first, per model.

The finger does not pluck every target: the machine takes the most confident
target first (``runtime.machine.choose_target``), so what the finger feels is
the precision of each frame's top few by confidence, not the pooled scores.
For each tea_shoot tile this ranks the model's targets by confidence and
counts, at each depth k, the share of the top k whose picking point hits a
shoot (the one-to-one pick rule of ``teapluck-vision eval``).

    python benchmarks/first_picks.py MODEL.onnx [MODEL.onnx ...] [--camera CAM] [--every N]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from teapluck.vision.dataset import default_root, instance_masks, load_dataset, read_image
from teapluck.vision.evaluate import match_analysis
from teapluck.vision.learned.model import LearnedModel
from teapluck.vision.stage import VisionStage

DEPTHS = (1, 3, 5, 10)


def first_picks(model: Path, items: list) -> dict[int, float]:
    """Depth k -> share of the top-k targets (by confidence, per tile) that are pick hits."""
    stage = VisionStage(LearnedModel.from_file(model))
    hit = dict.fromkeys(DEPTHS, 0)
    seen = dict.fromkeys(DEPTHS, 0)
    for it in items:
        img = read_image(it.image_path)
        _, m = match_analysis(stage.analyse(img), instance_masks(it, img.shape[:2]))
        hits = {t for t, _ in m.picks}
        order = np.argsort(-m.confidence, kind="stable")
        for k in DEPTHS:
            hit[k] += sum(1 for t in order[:k] if int(t) in hits)
            seen[k] += len(order[:k])
    return {k: hit[k] / max(seen[k], 1) for k in DEPTHS}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+", type=Path)
    ap.add_argument("--dataset", type=Path, default=default_root())
    ap.add_argument("--camera", help="only this camera's tiles (e.g. the held-out camera of a fold model)")
    ap.add_argument("--every", type=int, default=1, help="use every Nth tile (1: all)")
    a = ap.parse_args()
    if a.dataset is None or not a.dataset.is_dir():
        print("tea_shoot dataset not found (give --dataset or set TEAPLUCK_TEA_SHOOT)", file=sys.stderr)
        return 2
    items = [i for i in load_dataset(a.dataset).items if a.camera in (None, i.group)][:: a.every]
    print(f"{len(items)} tiles" + (f" of camera {a.camera}" if a.camera else ""))
    print("| model | " + " | ".join(f"top {k}" for k in DEPTHS) + " |")
    print("|---|" + "---|" * len(DEPTHS))
    for m in a.models:
        p = first_picks(m, items)
        print(f"| {m.name} | " + " | ".join(f"{p[k]:.3f}" for k in DEPTHS) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
