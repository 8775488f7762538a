"""Choosing the post-processing thresholds of a trained network on labelled tiles.

The network's maps do not say where "shoot" ends or which seed value makes a
seed; :class:`~.post.PostParams` (foreground and core thresholds, smallest
instance) do. After training they are picked on the training tiles by a grid
search through the run-time path (the network runs once per tile; every
candidate re-runs only the post-processing and the one-to-one scoring) and
stored in the model file, so the run time uses what was chosen. The score
is the mean of the instance F1 at IoU 0.5 and the picking-point F1, the two
things the finger needs.
"""
from __future__ import annotations

import itertools
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from teapluck.vision.learned.model import META_KEY, LearnedModel
from teapluck.vision.learned.post import PostParams

FG = (0.3, 0.4, 0.5, 0.6)
CORE = (0.3, 0.4, 0.5, 0.6)
MIN_PX = (40, 80, 160, 240)
MAX_TILES = 24  # tiles the search runs on (evenly spread over the given ones)


def objective(s: dict[str, Any]) -> float:
    """Mean of the instance F1 at IoU 0.5 and the picking-point F1."""
    pr, pp = s["pick_recall"], s["pick_precision"]
    pick_f1 = 2 * pr * pp / (pr + pp) if pr + pp else 0.0
    return 0.5 * (s["inst_f1_50"] + pick_f1)


def grid() -> list[PostParams]:
    return [PostParams(fg=f, core=c, min_px=m) for f, c, m in itertools.product(FG, CORE, MIN_PX)]


def tune(model: LearnedModel, frames: Sequence[tuple[np.ndarray, list[np.ndarray]]],
         candidates: Sequence[PostParams] | None = None, progress: Callable[[int, int], None] | None = None
         ) -> tuple[PostParams, list[dict[str, Any]]]:
    """The best candidate on ``frames`` ((BGR frame, shoot masks) pairs) and
    every candidate's pooled scores, best first. Ties keep the earlier candidate."""
    from teapluck.vision.evaluate import Counts, score_image
    from teapluck.vision.stage import VisionStage

    cands = list(candidates or grid())
    cache = [np.asarray(model.run(model.prepare(bgr)[0])) for bgr, _ in frames]
    rows: list[dict[str, Any]] = []
    current: list[np.ndarray] = []
    for n, p in enumerate(cands):
        stage = VisionStage(LearnedModel(lambda x: current[0], model.scale, post=p, colour=model.colour))
        total = Counts()
        for maps, (bgr, shoots) in zip(cache, frames):
            current[:] = [maps]
            total.add(score_image(stage.analyse(bgr), shoots))
        s = total.summary()
        rows.append({**asdict(p), "score": objective(s), **{key: s[key] for key in (
            "inst_f1_50", "inst_recall_50", "inst_precision_50", "pick_recall", "pick_precision")}})
        if progress is not None:
            progress(n + 1, len(cands))
    order = sorted(range(len(rows)), key=lambda i: (-rows[i]["score"], i))
    best = rows[order[0]]
    return PostParams(fg=best["fg"], core=best["core"], min_px=best["min_px"]), [rows[i] for i in order]


def write_post(path: Path, post: PostParams, extra: dict[str, Any] | None = None) -> None:
    """Store ``post`` (and ``extra``) in the model file's metadata, in place."""
    import onnx

    m = onnx.load(str(path))
    props = {p.key: p.value for p in m.metadata_props}
    meta = json.loads(props[META_KEY])
    meta.update(asdict(post))
    meta.update(extra or {})
    for p in m.metadata_props:
        if p.key == META_KEY:
            p.value = json.dumps(meta, sort_keys=True)
    tmp = path.with_suffix(".tmp.onnx")
    onnx.save(m, str(tmp))
    tmp.replace(path)
