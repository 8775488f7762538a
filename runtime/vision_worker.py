"""Vision off the core's thread: the latest frame in, a Detections event out.

A vision model can take longer per frame than the camera's period (a learned
model: tens of milliseconds against 33 ms at 30 fps). Frames are recorded at
the camera's rate whatever vision costs; vision takes the **latest** frame
whenever it is free and the machine wants detections, so no frame queue
grows, and the result reaches the core as a :class:`Detections` event like
any driver's. The machine consumes detections, never pixels, and detections
are logged as inputs, so a replay is exact however long vision took.

* :class:`VisionWorker` (live runs) is a thread of its own. The stage's heavy
  work (OpenCV, numba, onnxruntime) releases the GIL, so the core's force
  path keeps its latency while a frame is analysed.
* :class:`SimVision` (simulated runs, virtual time) is the same policy as a
  deterministic model: a frame taken at t gives its detections at
  t + ``latency_ns``; frames that arrive meanwhile wait in a one-frame slot,
  the latest kept. A simulated run and its replay are identical.
"""
from __future__ import annotations

import threading
from typing import Callable

from teapluck.drivers.camera import Frame
from teapluck.vocab.clock import Clock
from teapluck.vocab.events import Detections
from teapluck.vocab.targets import Target

Analyse = Callable[[Frame], "tuple[Target, ...]"]


class VisionWorker:
    """Runs ``analyse`` on the newest offered frame, on its own thread, while
    ``wanted()``; each result goes to ``put`` as a Detections event stamped
    on ``clock`` when it is ready (``frame_t_ns``: when the frame was taken).

    :meth:`offer` never blocks: it replaces the frame waiting in the slot
    (counted in :attr:`skipped`); a frame taken while the machine does not
    want detections is let go. An exception from ``analyse`` is kept in
    :attr:`error` (the first one) and counted in :attr:`failed`; the worker
    goes on with the next frame."""

    def __init__(self, analyse: Analyse, put: Callable[[Detections], None], clock: Clock,
                 wanted: Callable[[], bool] | None = None) -> None:
        self.analyse, self.put, self.clock = analyse, put, clock
        self.wanted = wanted or (lambda: True)
        self.analysed = self.skipped = self.failed = 0
        self.busy_ns = 0  # total time spent analysing
        self.error: str | None = None
        self._slot: Frame | None = None
        self._cv = threading.Condition()
        self._stop = False
        self._t = threading.Thread(target=self._run, name="vision", daemon=True)

    def start(self) -> "VisionWorker":
        self._t.start()
        return self

    def offer(self, frame: Frame) -> None:
        """The camera's newest frame (called by the camera thread)."""
        with self._cv:
            if self._slot is not None:
                self.skipped += 1
            self._slot = frame
            self._cv.notify()

    def _take(self) -> Frame | None:
        """The next frame to analyse: the one in the slot, if the machine
        wants detections now (else it is let go, and the next one waited for)."""
        with self._cv:
            while not self._stop:
                f, self._slot = self._slot, None
                if f is not None and self.wanted():
                    return f
                self._cv.wait()
            return None

    def _run(self) -> None:
        while True:
            frame = self._take()
            if frame is None:
                return
            t0 = self.clock.now_ns()
            try:
                targets = self.analyse(frame)
            except Exception as e:  # a bad frame must not end vision for the run
                self.failed += 1
                self.error = self.error or f"vision failed on frame {frame.index}: {e!r}"
                continue
            t1 = self.clock.now_ns()
            self.busy_ns += t1 - t0
            self.analysed += 1
            self.put(Detections(t1, frame.index, frame.t_ns, targets))

    def stats(self) -> dict[str, float | int | str | None]:
        """Frames analysed, frames skipped while busy, failures, mean time per frame."""
        return {"analysed": self.analysed, "skipped": self.skipped, "failed": self.failed,
                "mean_ms": round(self.busy_ns / self.analysed / 1e6, 3) if self.analysed else None,
                "error": self.error}

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        if self._t.is_alive():
            self._t.join(timeout=5.0)


class SimVision:
    """The worker's policy in virtual time, for :class:`~teapluck.drivers.sim.SimSource`.

    :meth:`offer` is called at each frame's time, :meth:`due` says when the
    frame being analysed has its result, and :meth:`complete` (called at that
    time) returns the Detections and starts on the latest frame that came
    meanwhile. With ``latency_ns = 0`` a frame's detections come at its own
    time, right after it."""

    def __init__(self, analyse: Analyse, latency_ns: int = 0,
                 wanted: Callable[[], bool] | None = None) -> None:
        self.analyse, self.latency_ns = analyse, int(latency_ns)
        self.wanted = wanted
        self.analysed = self.skipped = 0
        self._job: tuple[int, Frame] | None = None  # (due, frame)
        self._slot: Frame | None = None

    def _want(self) -> bool:
        return self.wanted is None or self.wanted()

    def offer(self, frame: Frame) -> None:
        if self._job is None:
            if self._want():
                self._job = (frame.t_ns + self.latency_ns, frame)
            return
        if self._slot is not None:
            self.skipped += 1
        self._slot = frame

    def due(self) -> int | None:
        return self._job[0] if self._job is not None else None

    def complete(self, t_ns: int) -> Detections:
        assert self._job is not None
        _, frame = self._job
        self._job = None
        det = Detections(t_ns, frame.index, frame.t_ns, self.analyse(frame))
        self.analysed += 1
        if self._slot is not None and self._want():
            self._job = (t_ns + self.latency_ns, self._slot)
        self._slot = None
        return det
