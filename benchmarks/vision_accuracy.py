"""Accuracy on tea_shoot with the instance scores, leave-one-camera-out.

Fit on four cameras, evaluate on the fifth (nothing is tuned on the held-out
camera), for each model *kind*:

* ``paper``: the paper's rule (Eq. 4 constants, nothing fitted);
* ``refit``: the paper's grid (Eq. 2) refitted on the four training cameras;
* ``v7``: the colour-region model (:func:`teapluck.vision.train.fit_colour_region`);
* ``learned``: a model file per fold, either found in ``--learned-dir``
  (``heldout-CAM.onnx``, and ``all.onnx`` for ``--fit-all``) or made there by
  ``--learned-train``, a command with ``{dataset}``, ``{out}`` and ``{seed}``
  filled in (``{dataset}`` is a folder of links to the fold's training tiles),
  e.g. ``--learned-train "teapluck-vision train {dataset} --out {out} --seed {seed}"``.
  The file is loaded as ``vision.model = "file"`` would load it.

``--fit-all`` also fits each kind on all tiles and evaluates on the same
tiles (how well it fits what it has seen). Every fold's counts go to
``--results`` (JSON, kept across runs: a fold already there is skipped, so
kinds can be added later), and the markdown tables are printed from it:
per held-out camera and pooled over the held-out sets (AP50 ranks the pooled
targets by confidence).

    python benchmarks/vision_accuracy.py [--kind paper,v7] [--camera CAM] [--fit-all]
        [--results benchmarks/vision_accuracy.json] [--learned-dir DIR] [--learned-train CMD]
"""
from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from teapluck.vision.cli import _box_pixels, sample_boxes
from teapluck.vision.dataset import Dataset, Item, default_root, instance_masks, load_dataset, read_image
from teapluck.vision.evaluate import Counts, evaluate
from teapluck.vision.fit import fit_grid
from teapluck.vision.model import LinearModel
from teapluck.vision.segment import LinearColorRule
from teapluck.vision.stage import VisionStage

KINDS = ("paper", "refit", "v7", "learned")
COLS = ("inst_precision_50", "inst_recall_50", "inst_f1_50", "inst_recall_25", "pick_recall", "pick_precision",
        "mask_ap50", "R_i", "R_m")


def refit_linear(items: list[Item], per_cam: int = 2, seed: int = 0) -> VisionStage:
    rng = np.random.default_rng(seed)
    by: dict[str, list[Item]] = {}
    for it in items:
        by.setdefault(it.group, []).append(it)
    pt, pb = [], []
    for _, its in sorted(by.items()):
        for it in its[:: max(1, len(its) // per_cam)][:per_cam]:
            img = read_image(it.image_path)
            t = np.zeros(img.shape[:2], np.uint8)
            for s in instance_masks(it, img.shape[:2]):
                t |= s
            bt, bb = sample_boxes(img, t, rng)
            pt.append(_box_pixels(img, bt))
            pb.append(_box_pixels(img, bb))
    return VisionStage(LinearModel(LinearColorRule(*fit_grid(np.vstack(pt), np.vstack(pb)).best)))


def fold_dataset(items: list[Item], where: Path) -> Path:
    """A folder of links (images/, labels/) to ``items``: a fold's training set."""
    (where / "images").mkdir(parents=True)
    (where / "labels").mkdir()
    for it in items:
        (where / "images" / it.image_path.name).symlink_to(it.image_path.resolve())
        if it.label_path is not None:
            (where / "labels" / it.label_path.name).symlink_to(it.label_path.resolve())
    return where


def learned_stage(fold: str, train: list[Item], a: argparse.Namespace) -> VisionStage:
    if not a.learned_dir:
        raise SystemExit("kind 'learned' needs --learned-dir (and --learned-train to make missing models)")
    out = Path(a.learned_dir) / ("all.onnx" if fold == "all" else f"heldout-{fold}.onnx")
    if not out.is_file():
        if not a.learned_train:
            raise SystemExit(f"{out}: no such model (give --learned-train to make it)")
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            ds = fold_dataset(train, Path(tmp) / "train")
            cmd = [w.format(dataset=ds, out=out, seed=a.seed) for w in shlex.split(a.learned_train)]
            print(f"  train: {' '.join(cmd)}", flush=True)
            subprocess.run(cmd, check=True)
    vc = SimpleNamespace(model="file", model_file=str(out), x=0.0, y=0.0, z=0.0, t=0.0, min_area=40,
                         max_area=200_000)
    return VisionStage.from_config(vc)


def make_stage(kind: str, fold: str, train: list[Item], a: argparse.Namespace) -> VisionStage:
    if kind == "paper":
        return VisionStage(LinearColorRule())
    if kind == "refit":
        return refit_linear(train)
    if kind == "v7":
        from teapluck.vision.train import fit_colour_region
        return VisionStage(fit_colour_region(train))
    return learned_stage(fold, train, a)


def to_record(c: Counts, fit_s: float, eval_s: float) -> dict:
    return {"counts": c.counts(), "ap_conf": np.concatenate(c.ap_conf).tolist() if c.ap_conf else [],
            "ap_tp": np.concatenate(c.ap_tp).astype(int).tolist() if c.ap_tp else [],
            "fit_s": round(fit_s, 1), "eval_s": round(eval_s, 1)}


def from_record(r: dict) -> Counts:
    c = Counts(**r["counts"])
    c.ap_conf = [np.array(r["ap_conf"], np.float64)]
    c.ap_tp = [np.array(r["ap_tp"], bool)]
    return c


def run_fold(kind: str, fold: str, ds: Dataset, a: argparse.Namespace) -> dict:
    train = list(ds.items) if fold == "all" else [i for i in ds.items if i.group != fold]
    test = list(ds.items) if fold == "all" else [i for i in ds.items if i.group == fold]
    t0 = time.perf_counter()
    stage = make_stage(kind, fold, train, a)
    t1 = time.perf_counter()
    rep = evaluate(stage, ds, test)
    return to_record(rep.total, t1 - t0, time.perf_counter() - t1)


def row(name: str, c: Counts) -> str:
    s = c.summary()
    cells = [f"{s[k]:.3f}" for k in COLS[:-2]] + [f"{100 * s['R_i']:.1f} % / {100 * s['R_m']:.1f} %"]
    return f"| {name} | {c.n_shoots} | {c.n_targets} | " + " | ".join(cells) + " |"


def print_tables(res: dict, cams: list[str]) -> None:
    head = ("| held-out camera | shoots | targets | P@.5 | R@.5 | F1@.5 | R@.25 | pick R | pick P | AP50 | "
            "paper's rule R_i / R_m |\n|---|---|---|---|---|---|---|---|---|---|---|")
    for kind in KINDS:
        folds = {k.split("/", 1)[1]: from_record(v) for k, v in res.items() if k.startswith(kind + "/")}
        if not folds:
            continue
        print(f"\n### {kind}\n\n{head}")
        pooled = Counts()
        for cam in cams:
            if cam in folds:
                print(row(cam, folds[cam]))
                pooled.add(folds[cam])
        if pooled.n_images:
            print(row("pooled", pooled))
        if "all" in folds:
            print(row("fitted on all, same tiles", folds["all"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kind", default="paper,v7", help=f"comma-separated, of {', '.join(KINDS)}")
    ap.add_argument("--camera", action="append", help="only this held-out camera (repeatable)")
    ap.add_argument("--fit-all", action="store_true", help="also fit on all tiles, evaluate on the same")
    ap.add_argument("--no-loco", action="store_true", help="skip the leave-one-camera-out folds")
    ap.add_argument("--results", default=str(Path(__file__).with_name("vision_accuracy.json")))
    ap.add_argument("--redo", action="store_true", help="recompute folds already in --results")
    ap.add_argument("--learned-dir")
    ap.add_argument("--learned-train")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    kinds = [k.strip() for k in a.kind.split(",") if k.strip()]
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        raise SystemExit(f"--kind: unknown {', '.join(bad)} (known: {', '.join(KINDS)})")
    root = default_root()
    if root is None:
        print("tea_shoot data set not found (set TEAPLUCK_TEA_SHOOT)")
        return
    ds = load_dataset(root)
    cams = sorted(ds.groups())
    folds = ([] if a.no_loco else (a.camera or cams)) + (["all"] if a.fit_all else [])
    rpath = Path(a.results)
    res = json.loads(rpath.read_text()) if rpath.is_file() else {}
    for kind in kinds:
        for fold in folds:
            key = f"{kind}/{fold}"
            if key in res and not a.redo:
                continue
            rec = run_fold(kind, fold, ds, a)
            res[key] = rec
            rpath.write_text(json.dumps(res, sort_keys=True) + "\n")
            s = from_record(rec).summary()
            print(f"{key:22s} F1@.5 {s['inst_f1_50']:.3f} R@.25 {s['inst_recall_25']:.3f} pickR "
                  f"{s['pick_recall']:.3f} pickP {s['pick_precision']:.3f} AP50 {s['mask_ap50']:.3f} "
                  f"R_i {s['R_i']:.3f}  fit {rec['fit_s']:.0f} s eval {rec['eval_s']:.0f} s", flush=True)
    print_tables(res, cams)


if __name__ == "__main__":
    sys.exit(main())
