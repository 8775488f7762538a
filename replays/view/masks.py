"""Segmentation masks of the logged frames with the logged configuration's
vision stage, on a worker thread (JPEG decoding and the segmentation
release the GIL), lazily: by default only for the frames the machine chose
a target from."""
from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np

FRAME_RING = 64  # encoded frames kept for lazy masks (detections lag their frames)
MASK_QUEUE = 16  # frames waiting for the mask worker (each holds a ~1 MB log chunk): bursts never block the converter
MASK_MODES = ("attempts", "all", "none")


def section(cfg: dict[str, Any], name: str) -> dict[str, Any]:
    """A configuration section of the log's metadata; ``{}`` where it is not a table."""
    v = cfg.get(name)
    return v if isinstance(v, dict) else {}


class Masks:
    """Lazy segmentation masks with the logged configuration's vision stage,
    computed on a worker thread (JPEG decoding and the segmentation release
    the GIL) so they overlap the rest of the conversion; a short queue keeps
    memory bounded. :meth:`close` waits for the last and re-raises a failure."""

    def __init__(self, rec: Any, cfg: dict[str, Any], mode: str) -> None:
        if mode not in MASK_MODES:
            raise ValueError(f"masks: must be one of {', '.join(MASK_MODES)}, got {mode!r}")
        self.rec, self.mode = rec, mode
        self.problems: list[str] = []
        self.frames: OrderedDict[int, tuple[str, bytes]] = OrderedDict()
        self.dets: OrderedDict[int, int] = OrderedDict()  # seq -> frame_t_ns of recent detections with targets
        self.done: set[int] = set()
        self.count = 0
        self._stage: Any = None
        self._vision = section(cfg, "vision")
        self._queue: Any = None
        self._thread: Any = None
        self._error: BaseException | None = None

    def frame(self, t_ns: int, fmt: str, data: bytes) -> None:
        if self.mode == "all":
            self._submit(t_ns, fmt, data)
        elif self.mode == "attempts":
            self.frames[t_ns] = (fmt, data)
            while len(self.frames) > FRAME_RING:
                self.frames.popitem(last=False)

    def detected(self, seq: int, frame_t_ns: int) -> None:
        """Detections input ``seq`` found targets in the frame at ``frame_t_ns``."""
        if self.mode == "attempts":
            self.dets[seq] = frame_t_ns
            while len(self.dets) > FRAME_RING:
                self.dets.popitem(last=False)

    def transition(self, d: dict[str, Any]) -> None:
        """A transition caused by a detections input (same ``seq``) chose a
        target from that input's frame: mask it. (Looked up by ``seq``, not
        "the last detections": a batch's detections are handled before its
        transitions.)"""
        if self.mode != "attempts" or d.get("internal"):
            return
        seq = d.get("seq")
        t = None if seq is None else self.dets.get(seq)
        if t is not None and t not in self.done and t in self.frames:
            self.done.add(t)
            self._submit(t, *self.frames[t])

    def _submit(self, t_ns: int, fmt: str, data: bytes) -> None:
        import queue
        import threading

        if self._error is not None:
            raise self._error
        if self._thread is None:
            self._queue = queue.Queue(MASK_QUEUE)
            self._thread = threading.Thread(target=self._work, name="teapluck-masks", daemon=True)
            self._thread.start()
        self._queue.put((t_ns, fmt, data))

    def _work(self) -> None:
        from contextlib import nullcontext

        from teapluck.vision.segment import without_compiled_kernels

        # a few masks (one per attempt) do not repay numba's start-up;
        # every frame's mask (``all``) does
        with nullcontext() if self.mode == "all" else without_compiled_kernels():
            while True:
                item = self._queue.get()
                if item is None:
                    return
                if self._error is None:
                    try:
                        self._mask(*item)
                    except BaseException as e:  # re-raised on the converting thread
                        self._error = e

    def close(self) -> None:
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        if self._error is not None:
            raise self._error

    def _make_stage(self) -> Any:
        """The logged configuration's vision stage; ``False`` (masks off, a
        problem saying why) when the log's vision settings are unusable."""
        from teapluck.runtime.config import Config, VisionConfig
        from teapluck.vocab.errors import ConfigError
        from teapluck.vision.stage import VisionStage

        known = VisionConfig().__dict__
        try:
            cfg = Config()
            cfg.update({"vision": {k: v for k, v in self._vision.items() if k in known}})
            return VisionStage.from_config(cfg.check().vision)
        except (ConfigError, ValueError, TypeError, OSError) as e:
            self.problems.append(f"no masks: the log's vision configuration is unusable ({e})")
            return False

    def _mask(self, t_ns: int, fmt: str, data: bytes) -> None:
        import cv2
        import rerun as rr

        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            return
        if self._stage is None:
            self._stage = self._make_stage()
        if self._stage is False:
            return
        mask = (self._stage.segment(img) > 0).astype(np.uint8)
        # class 1 inside, 2 on the outline (a 1-pixel morphological gradient): visible on green leaves
        mask[cv2.morphologyEx(mask, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0] = 2
        # set_time is per thread: this worker's clock, not the converter's
        rr.set_time("run_time", duration=np.timedelta64(t_ns, "ns"), recording=self.rec)
        rr.log("camera/image/mask", rr.SegmentationImage(mask, opacity=1.0), recording=self.rec)
        self.count += 1
