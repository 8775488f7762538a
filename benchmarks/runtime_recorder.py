"""The recorder under a live load: 1 kHz force samples + 30 fps 1080p JPEG.

Feeds a threaded :class:`McapRecorder` at the real rate for ``--seconds``
(wall clock) and reports: messages written vs submitted (drops: must be 0),
the longest the producer waited on the recorder, flushes (the writer must
flush at least once a second), the file size and the process's CPU share.
Baseline, same run: force samples only.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from teapluck.replays.logs import LogReader
from teapluck.runtime.config import Config
from teapluck.runtime.recorder import McapRecorder
from teapluck.vocab.events import ForceSample


def one_jpeg() -> bytes:
    from teapluck.drivers.scenes import Scene

    img, _ = Scene.random(np.random.default_rng(1), 1920, 1080, 40).render()
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    return buf.tobytes()


def run(seconds: float, frames: bool, path: Path) -> dict:
    jpeg = one_jpeg() if frames else b""
    rec = McapRecorder(path, {"config": Config().to_dict()}, threaded=True)
    flushes = [0]
    orig = rec._w.flush

    def counting_flush() -> None:
        flushes[0] += 1
        orig()
    rec._w.flush = counting_flush  # type: ignore[method-assign]
    cpu0, t0 = os.times(), time.monotonic()
    n = nf = 0
    worst_wait = 0.0
    next_frame = t0
    seq = 0
    while (now := time.monotonic()) - t0 < seconds:
        due = int((now - t0) * 1000)
        while n < due:
            seq += 1
            w0 = time.monotonic()
            rec.input(seq, ForceSample(n * 1_000_000, n * 1000, 1312, 4.0 + 0.001 * (n % 100)))
            worst_wait = max(worst_wait, time.monotonic() - w0)
            n += 1
        if frames and now >= next_frame:
            rec.frame(nf, int((now - t0) * 1e9), jpeg, "jpeg")
            nf += 1
            next_frame += 1 / 30
        time.sleep(0.0005)
    rec.close()
    cpu1, t1 = os.times(), time.monotonic()
    written = sum(1 for _ in LogReader(path).messages())
    cpu = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    return {"submitted": n + nf, "written": written, "frames": nf, "flushes": flushes[0],
            "wall_s": t1 - t0, "cpu_share": cpu / (t1 - t0), "worst_submit_ms": worst_wait * 1e3,
            "mb": path.stat().st_size / 1e6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        for label, frames in (("baseline: force only", False), ("force + 30 fps 1080p JPEG", True)):
            r = run(a.seconds, frames, Path(d) / f"{frames}.mcap")
            drops = r["submitted"] - r["written"]
            print(f"{label:28s} {r['wall_s']:.0f} s: {r['written']} messages ({r['frames']} frames), "
                  f"drops {drops}, flushes {r['flushes']} ({r['flushes'] / r['wall_s']:.1f}/s), "
                  f"worst submit {r['worst_submit_ms']:.2f} ms, CPU {100 * r['cpu_share']:.0f}% of one core, "
                  f"{r['mb']:.0f} MB")


if __name__ == "__main__":
    main()
