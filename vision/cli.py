"""``teapluck-vision``: fit, eval and segment from the shell.

    teapluck-vision eval DATASET [--model FILE] [--json] [--group-by prefix|folder|none|CSV]
                                 [--overlays DIR] [--resize F]
    teapluck-vision fit DATASET --out FILE [--kind linear|colour-region] [--boxes CSV]
                                [--boxes-per-image 10] [--seed 0] [--json]
    teapluck-vision segment IMAGE --out MASK.png [--model FILE]
    teapluck-vision predict IMAGES... --out DIR [--model FILE] [--overlays [DIR]]

``eval`` prints the instance scores first (one-to-one IoU matching, picking
points, mask AP50), then the paper's R_i/R_m. ``predict`` writes a 16-bit
instance label PNG and a JSON of the targets per image (plain images, no
labels needed). ``fit --kind linear`` samples ten 10x10 tender boxes (inside label polygons)
and ten background boxes per image (or reads a boxes CSV ``image,x,y,kind``
with kind tender|background, box top-left corner in pixels), fits each image
on the paper's grid and writes the max-margin fit of all pixels (the Table 1
rows and average are printed). Errors are one line on stderr, exit code 2.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from teapluck.vision.dataset import DatasetError, Item, instance_masks, load_dataset, read_image
from teapluck.vision.evaluate import evaluate
from teapluck.vision.fit import average, fit_grid
from teapluck.vision.model import LinearModel, ModelFileError, load_model, save_model
from teapluck.vision.segment import ImageFormatError, LinearColorRule
from teapluck.vision.stage import VisionStage
from teapluck.vocab.errors import TeapluckError
from teapluck.vocab.exits import EXIT_OK, EXIT_USAGE


class CliError(TeapluckError):
    """A command line that cannot be carried out (a missing or wrong argument)."""


def sample_boxes(img: np.ndarray, tender: np.ndarray, rng: np.random.Generator, per_image: int = 10,
                 size: int = 10) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """Top-left corners of ``per_image`` boxes fully inside tender pixels and
    as many fully in background (random, seeded)."""
    h, w = tender.shape
    ii = cv2.integral(tender.astype(np.uint8))
    cnt = ii[size:, size:] - ii[:-size, size:] - ii[size:, :-size] + ii[:-size, :-size]
    out = []
    for want in (size * size, 0):
        ys, xs = np.nonzero(cnt[: h - size + 1, : w - size + 1] == want)
        if len(ys) == 0:
            out.append([])
            continue
        pick = rng.choice(len(ys), size=min(per_image, len(ys)), replace=False)
        out.append([(int(xs[p]), int(ys[p])) for p in sorted(pick)])
    return out[0], out[1]


def _box_pixels(img: np.ndarray, corners: list[tuple[int, int]], size: int = 10) -> np.ndarray:
    if not corners:
        return np.zeros((0, 3), np.uint8)
    px = [img[y:y + size, x:x + size].reshape(-1, 3)[:, ::-1] for x, y in corners]  # BGR -> RGB
    return np.vstack(px)


def _read_boxes(path: Path) -> dict[str, dict[str, list[tuple[int, int]]]]:
    out: dict[str, dict[str, list[tuple[int, int]]]] = {}
    try:
        with open(path, newline="") as f:
            for ln, row in enumerate(csv.reader(f), 1):
                if not row or row[0].startswith("#") or (ln == 1 and row[0].strip() == "image"):
                    continue
                if len(row) != 4 or row[3].strip() not in ("tender", "background"):
                    raise CliError(f"{path}:{ln}: need 'image,x,y,tender|background'")
                try:
                    x, y = int(row[1]), int(row[2])
                except ValueError:
                    raise CliError(f"{path}:{ln}: x and y must be integers") from None
                out.setdefault(Path(row[0].strip()).stem, {"tender": [], "background": []})[row[3].strip()].append((x, y))
    except OSError as e:
        raise CliError(f"{path}: cannot read boxes file ({e})") from None
    return out


def _zooms(text: str) -> tuple[float, ...]:
    from teapluck.vision.train import check_zooms
    try:
        return check_zooms([float(v) for v in text.split(",")])
    except ValueError as e:
        why = e if "zooms" in str(e) else "need factors separated by commas, e.g. 0.7,1,1.4"
        raise argparse.ArgumentTypeError(f"{text!r}: {why}") from None


def cmd_fit(a: argparse.Namespace) -> int:
    ds = load_dataset(a.dataset, a.group_by)
    if a.kind == "colour-region":
        from teapluck.vision.train import ZOOMS, check_zooms, fit_colour_region
        zooms = a.zooms or check_zooms(ZOOMS)
        model = fit_colour_region(ds.items, a.min_area, a.max_area, zooms=zooms)
        save_model(model, a.out, {"trained_on": sorted({i.group for i in ds.items}), "zooms": list(zooms)})
        print(json.dumps({"model": str(a.out), **model.meta()}) if a.json else f"wrote {a.out} ({model.kind})")
        return EXIT_OK
    rng = np.random.default_rng(a.seed)
    boxes = _read_boxes(Path(a.boxes)) if a.boxes else None
    rows, all_t, all_b = [], [], []
    items: list[Item] = ds.items[: a.max_images] if a.max_images else ds.items
    for it in items:
        img = read_image(it.image_path)
        if boxes is not None:
            if it.name not in boxes:
                continue
            bt, bb = boxes[it.name]["tender"], boxes[it.name]["background"]
            for x, y in bt + bb:
                if x < 0 or y < 0 or x + 10 > img.shape[1] or y + 10 > img.shape[0]:
                    raise CliError(f"{a.boxes}: box at ({x},{y}) outside {it.image_path} ({img.shape[1]}x{img.shape[0]})")
        else:
            tender = np.zeros(img.shape[:2], np.uint8)
            for s in instance_masks(it, img.shape[:2]):
                tender |= s
            bt, bb = sample_boxes(img, tender, rng, a.boxes_per_image)
        pt, pb = _box_pixels(img, bt), _box_pixels(img, bb)
        if len(pt) == 0 or len(pb) == 0:
            continue
        r = fit_grid(pt, pb)
        rows.append((it.name, r))
        all_t.append(pt)
        all_b.append(pb)
    if not rows:
        raise CliError(f"{a.dataset}: no image yielded both tender and background boxes")
    pooled = fit_grid(np.vstack(all_t), np.vstack(all_b))
    save_model(LinearModel(LinearColorRule(*pooled.best)), a.out,
               {"fit": {"feasible": pooled.feasible, "eps": pooled.eps, "first": pooled.first,
                        "n_frac": pooled.n_frac, "m_frac": pooled.m_frac}})
    avg = average([r for _, r in rows])
    if a.json:
        print(json.dumps({"images": {n: r.to_dict() for n, r in rows}, "average_best": avg,
                          "average_first": average([r for _, r in rows], "first"),
                          "pooled": pooled.to_dict(), "model": str(a.out), "default": "best (max margin)"}))
        return EXIT_OK
    print("image                                         feas    x      y      z      T     n/N    m/M   first-found")
    for n, r in rows:
        b = r.best
        print(f"{n[:44]:44s}  {'yes' if r.feasible else 'NO '}  {b[0]:5.2f}  {b[1]:5.2f}  {b[2]:5.2f}  {b[3]:5.1f}"
              f"  {r.n_frac:.3f}  {r.m_frac:.3f}  {r.first}")
    print(f"average (max margin)  x={avg[0]} y={avg[1]} z={avg[2]} T={avg[3]}")
    p = pooled.best
    state = "Eq. 2 met" if pooled.feasible else (f"Eq. 2 NOT met: best trade-off at e={pooled.eps:.3f}")
    print(f"pooled fit ({pooled.n_tender}+{pooled.n_background} px): x={p[0]} y={p[1]} z={p[2]} T={p[3]}  "
          f"n/N={pooled.n_frac:.3f} m/M={pooled.m_frac:.3f}  {state}; first found {pooled.first}")
    print(f"wrote {a.out} (max-margin pooled fit)")
    return EXIT_OK


MODEL_HELP = ("'default' (the learned shoot-instance model shipped with teapluck), 'linear' "
              "(the paper's colour rule, Eq. 4) or a model file (.npz from fit, .onnx from train)")


def _stage(a: argparse.Namespace, default: str = "default") -> VisionStage:
    """The vision stage ``--model`` names (``default``, ``linear`` or a file)."""
    name = a.model or default
    if name == "default":
        from teapluck.vision.learned.model import LearnedModel, default_path

        model = LearnedModel.from_file(default_path(), name="default")
    elif name == "linear":
        model = LinearModel()
    else:
        model = load_model(name)
    return VisionStage(model, a.min_area, a.max_area)


def cmd_eval(a: argparse.Namespace) -> int:
    ds = load_dataset(a.dataset, a.group_by)
    rep = evaluate(_stage(a), ds, overlays=Path(a.overlays) if a.overlays else None, resize=a.resize)
    if a.json:
        print(json.dumps(rep.to_json(a.per_image)))
    else:
        print(rep.table())
        if rep.warnings:
            print(f"{len(rep.warnings)} warnings (first: {rep.warnings[0]})")
    return EXIT_OK


def cmd_predict(a: argparse.Namespace) -> int:
    from teapluck.vision.predict import predict

    out = Path(a.out)
    ov = None if a.overlays is None else (out if a.overlays == "" else Path(a.overlays))
    res = predict(_stage(a), a.images, out, ov)
    if not res.written:
        first = f" (first: {res.warnings[0]})" if res.warnings else ""
        raise CliError(f"{' '.join(a.images)}: no image to predict on{first}")
    if a.json:
        print(json.dumps({"out": str(out), "images": res.written, "n_targets": res.n_targets,
                          "warnings": res.warnings, "n_warnings": len(res.warnings)}))
    else:
        print(f"{len(res.written)} images, {res.n_targets} targets -> {out}")
        if res.warnings:
            print(f"{len(res.warnings)} warnings (first: {res.warnings[0]})")
    return EXIT_OK


MASK_SUFFIXES = (".png", ".bmp", ".tif", ".tiff", ".jpg", ".jpeg")


def cmd_segment(a: argparse.Namespace) -> int:
    out = Path(a.out)
    if out.is_dir():
        raise CliError(f"--out {out}: is a directory; give a file name such as {out / 'mask.png'}")
    if out.suffix.lower() not in MASK_SUFFIXES:
        raise CliError(f"--out {out}: a mask is an image: end the name in {', '.join(MASK_SUFFIXES)}")
    img = read_image(a.image)
    st = _stage(a, default="linear")
    an = st.analyse(img)
    try:
        written = cv2.imwrite(str(out), an.mask)
    except cv2.error as e:
        raise CliError(f"--out {out}: cannot write the mask ({str(e).strip().splitlines()[-1]})") from None
    if not written:
        raise CliError(f"--out {out}: cannot write mask")
    print(json.dumps({"targets": [t.to_dict() for t in an.targets]}) if a.json else f"{len(an.targets)} targets; mask -> {a.out}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teapluck-vision", description="Tender-leaf vision: fit, eval, segment, predict")
    sub = p.add_subparsers(dest="cmd", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--min-area", type=int, default=40)
    common.add_argument("--max-area", type=int, default=200_000)
    common.add_argument("--json", action="store_true", help="one JSON object on stdout")
    common.add_argument("--group-by", default="prefix", help="prefix | folder | none | CSV file name,group")
    f = sub.add_parser("fit", parents=[common], help="fit a model file from labelled images")
    f.add_argument("dataset")
    f.add_argument("--out", required=True)
    f.add_argument("--kind", choices=["linear", "colour-region"], default="linear")
    f.add_argument("--boxes", help="CSV image,x,y,tender|background (10x10 boxes)")
    f.add_argument("--boxes-per-image", type=int, default=10)
    f.add_argument("--max-images", type=int, default=0)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--zooms", type=_zooms, default=None, metavar="Z,Z,...",
                   help="colour-region: also train on the tiles resized by these factors "
                        "(default 0.7,1,1.4; 1 fits on the tiles as taken only)")
    f.set_defaults(fn=cmd_fit)
    e = sub.add_parser("eval", parents=[common],
                       help="instance scores (IoU matching, picks, AP50), the paper's R_i/R_m, pixel scores")
    e.add_argument("dataset")
    e.add_argument("--model", help=f"{MODEL_HELP}; default: default")
    e.add_argument("--overlays", help="write overlay images to this folder")
    e.add_argument("--resize", type=float, default=1.0)
    e.add_argument("--per-image", action="store_true")
    e.set_defaults(fn=cmd_eval)
    s = sub.add_parser("segment", parents=[common], help="mask and targets of one image")
    s.add_argument("image")
    s.add_argument("--out", required=True)
    s.add_argument("--model", help=f"{MODEL_HELP}; default: linear")
    s.set_defaults(fn=cmd_segment)
    from teapluck.vision.learned.cli_train import add_parser as add_train
    add_train(sub, common)
    pr = sub.add_parser("predict", parents=[common], help="instance label PNG + targets JSON per image")
    pr.add_argument("images", nargs="+", help="image files or folders of images (no labels needed)")
    pr.add_argument("--out", required=True, help="output folder: NAME.png (16-bit labels) and NAME.json")
    pr.add_argument("--model", help=f"{MODEL_HELP}; default: default")
    pr.add_argument("--overlays", nargs="?", const="", default=None, metavar="DIR",
                    help="also write overlay pictures (to DIR, or as NAME_overlay.jpg in --out)")
    pr.set_defaults(fn=cmd_predict)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return int(a.fn(a))
    except (CliError, DatasetError, ModelFileError, ImageFormatError, ValueError, OSError) as e:
        print(f"teapluck-vision: error: {e}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
