"""Speed of segmentation (item 1) and segmentation + detection (item 2) per
1920x1080 frame on one core, against the naive numpy float path in the same
run. Frames: the tea_shoot dev tiles resized to 1080p (random noise if the
data set is absent). Each figure is the median over frames of each frame's
median time (ms); segment + detect also gives the 90th percentile and the
maximum over frames, as its cost grows with the targets found.

The learned shoot-instance model (``--learned``, default: the shipped
``vision.model = "default"``) runs on one onnxruntime intra-op thread, beside
the colour-region model v7 (``--model FILE``, a fitted ``.npz``) in the same
run, with the split of its time into preparation (resize, layout), the
network and the post-processing.

    /tmp/venv/bin/python benchmarks/vision_speed.py [--model V7.npz] [--learned FILE.onnx | --no-learned]
"""
from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from teapluck.vision.dataset import default_root, load_dataset, read_image
from teapluck.vision.model import load_model
from teapluck.vision.segment import LinearColorRule, compiled_kernels, naive_mask, without_compiled_kernels
from teapluck.vision.stage import VisionStage


def per_frame(fn, frames, reps, clock=time.perf_counter):
    """Per frame, the median of ``reps`` timed calls (ms): a frame's cost
    without the machine's noise. ``clock=time.process_time`` gives the CPU
    time instead (one thread: the time on one core, whatever else runs)."""
    ts = np.empty((reps, len(frames)))
    for r in range(reps):
        for i, f in enumerate(frames):
            t = clock()
            fn(f)
            ts[r, i] = clock() - t
    return 1e3 * np.median(ts, axis=0)


def med(fn, frames, reps):
    return float(np.median(per_frame(fn, frames, reps)))


def dist(fn, frames, reps, clock=time.perf_counter) -> str:
    """Median and 90th percentile over frames of the per-frame medians."""
    pf = per_frame(fn, frames, reps, clock)
    return f"{np.median(pf):7.2f} ms   (p90 over frames {np.percentile(pf, 90):.2f}, max {pf.max():.2f})"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model")
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--learned", help="learned .onnx model (default: the shipped one)")
    ap.add_argument("--no-learned", action="store_true")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    root = default_root()
    if root is not None:
        ds = load_dataset(root)
        step = max(1, len(ds.items) // a.frames)
        frames = [cv2.resize(read_image(it.image_path), (1920, 1080), interpolation=cv2.INTER_AREA)
                  for it in ds.items[::step][: a.frames]]
        src = f"{len(frames)} tea_shoot tiles resized to 1920x1080"
    else:
        rng = np.random.default_rng(0)
        frames = [rng.integers(0, 256, (1080, 1920, 3), dtype=np.uint8) for _ in range(a.frames)]
        src = "random 1920x1080 frames (tea_shoot not found)"
    rule = LinearColorRule()
    for f in frames:
        want = naive_mask(f, rule.x, rule.y, rule.z, rule.t)
        assert np.array_equal(rule.mask(f), want) and np.array_equal(rule.mask_opencv(f), want)
    naive = med(lambda f: naive_mask(f, rule.x, rule.y, rule.z, rule.t), frames, 2)
    table = med(rule.mask_table, frames, 3)
    opencv = med(rule.mask_opencv, frames, 20)
    fast = med(rule.mask, frames, 20)
    st = VisionStage(rule)
    full = dist(st, frames, 10)

    def plain(stage):  # the same stage on the numpy/OpenCV paths (what runs without numba)
        def run(f):
            with without_compiled_kernels():
                return stage(f)
        return run

    for f in frames:
        assert st(f) == plain(st)(f)
    full_plain = dist(plain(st), frames, 10)
    print(f"frames: {src}; one OpenCV thread; masks verified equal to the float64 reference")
    print(f"naive numpy float64 mask   {naive:7.2f} ms")
    print(f"(G,B)->R table (numpy)     {table:7.2f} ms")
    print(f"OpenCV fixed-point mask    {opencv:7.2f} ms   {naive / opencv:5.1f}x naive  (the path without numba)")
    kind = "compiled (numba)" if compiled_kernels() is not None else "OpenCV: no numba"
    print(f"exact mask, {kind:<15s}{fast:7.2f} ms   {naive / fast:5.1f}x naive")
    print(f"segment + detect (paper)   {full}")
    print(f"  ... the same, CPU time   {dist(st, frames, 3, time.process_time)}")
    print(f"  ... numpy/OpenCV paths   {full_plain}")
    if a.model:
        m = load_model(a.model)
        st2 = VisionStage(m)
        print(f"segment + detect ({m.kind}) {dist(st2, frames, 10)}")
        print(f"  ... the same, CPU time   {dist(st2, frames, 3, time.process_time)}")
        print(f"  ... numpy/OpenCV paths   {dist(plain(st2), frames, 10)}")
    if not a.no_learned:
        learned(a.learned, frames)


def learned(path: str | None, frames: list[np.ndarray]) -> None:
    """The learned model per 1080p frame on one core, and where its time goes."""
    from teapluck.vision.learned.model import LearnedModel, default_path
    from teapluck.vision.learned.post import instances, targets_of

    m = LearnedModel.from_file(path or default_path(), threads=1)
    st = VisionStage(m)
    for f in frames[:2]:
        st(f)  # onnxruntime's first runs allocate
    print(f"segment + detect (learned, {m.name}, onnxruntime 1 thread) {dist(st, frames, 5)}")
    print(f"  ... the same, CPU time                {dist(st, frames, 3, time.process_time)}")
    x, size = m.prepare(frames[0])
    maps = m.run(x)[0]
    t_prep = med(m.prepare, frames, 5)
    t_net = med(lambda f: m.run(x), frames[:8], 3)

    def post(_f):
        lab, prob = instances(maps, size, m.post)
        targets_of(lab, prob, frames[0].shape[1] / size[0], st.min_area, st.max_area)

    t_post = med(post, frames[:8], 5)
    print(f"  ... prepare {t_prep:.1f} ms, network {t_net:.1f} ms ({x.shape[3]}x{x.shape[2]} input), "
          f"instances + targets {t_post:.1f} ms")
    print(f"  ... analyse (with the 1080p label image) {dist(st.analyse, frames, 3)}")


if __name__ == "__main__":
    main()
