"""A live run: the real finger over its serial link, a camera, a positioner.

Threads: the finger's reader and heartbeat (in the driver), the camera (grab
-> record every frame -> offer it to vision), vision (the latest frame ->
detections event, :class:`~teapluck.runtime.vision_worker.VisionWorker`), the
positioner, the recorder's writer, and **one** core thread that dispatches
everything from one queue. The main thread only waits, prints status, and turns SIGINT,
SIGTERM and SIGHUP into a stop event, so the stop command leaves as soon as
the core takes it -- well within 100 ms of the signal. The handlers are in
place from the first line of :func:`run_live`: a signal during start-up
(vision compile, handshake) is queued and stops the run before its first
step, with the log finished and its summary written.
"""
from __future__ import annotations

import gc
import math
import sys
import threading
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Callable

import numpy as np

from teapluck.drivers.camera import Camera, CameraError, ImageFolderCamera, OpenCVCamera, SyntheticCamera
from teapluck.drivers.finger import Finger, FingerError
from teapluck.drivers.positioner import Positioner
from teapluck.drivers.scenes import Scene
from teapluck.drivers.serial_finger import SerialFinger
from teapluck.runtime.assemble import assemble
from teapluck.runtime.config import Config, settle_clamp_stop
from teapluck.runtime.core import QueueSource
from teapluck.runtime.recorder import McapRecorder, NullRecorder, Recorder
from teapluck.runtime.run import FramePipeline, RunResult, looking, resolve_vision_model, run_metadata
from teapluck.runtime.signals import on_stop_signals, signal_name
from teapluck.runtime.vision_worker import VisionWorker
from teapluck.vision.stage import VisionStage
from teapluck.vocab.clock import Clock, MonotonicClock
from teapluck.vocab.commands import SetCalibration
from teapluck.vocab.errors import ConfigError, TeapluckError
from teapluck.vocab.events import PositionerArrived, Start, StopRequest
from teapluck.vocab.exits import EXIT_FAIL, EXIT_OK, SIGNAL_EXIT


class LiveError(TeapluckError):
    """A live run could not start (port, camera, log). ``signum``: the stop
    signal that came while it was starting, if one did."""

    signum: int | None = None


class CameraThread:
    """Grabs frames, records each and offers it to vision: it never waits on
    vision, so frames are recorded at the camera's rate."""

    def __init__(self, camera: Camera, pipeline: FramePipeline) -> None:
        self.camera, self.pipeline = camera, pipeline
        self._stop = threading.Event()
        self.frames = 0
        self.error: str | None = None
        self._t = threading.Thread(target=self._run, name="camera", daemon=True)

    def start(self) -> "CameraThread":
        self._t.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.camera.read()
            except CameraError as e:
                self.error = str(e)
                return
            if frame is None:
                continue
            self.pipeline(frame)
            self.frames += 1

    def close(self) -> None:
        self._stop.set()
        self._t.join(timeout=2.0)
        self.camera.close()


class TravelPositioner(Positioner):
    """A simulated positioner for live runs: travels in real time at a set
    speed on a thread of its own and reports arrival as an event."""

    def __init__(self, source: QueueSource, clock: Clock, speed_mm_s: float) -> None:
        self.source, self.clock, self.speed = source, clock, speed_mm_s
        self.pos = (0.0, 0.0)
        self._gen = 0
        self._cv = threading.Condition()
        self._closed = False

    def move_to(self, x_mm: float, y_mm: float, t_ns: int) -> None:
        with self._cv:
            self._gen += 1
            gen = self._gen
        travel = math.hypot(x_mm - self.pos[0], y_mm - self.pos[1]) / self.speed + 0.05
        threading.Thread(target=self._arrive, args=(gen, x_mm, y_mm, travel), daemon=True).start()

    def _arrive(self, gen: int, x: float, y: float, travel: float) -> None:
        with self._cv:
            self._cv.wait_for(lambda: self._closed or self._gen != gen, timeout=travel)
            if self._closed or self._gen != gen:
                return
        self.pos = (x, y)
        self.source.put(PositionerArrived(self.clock.now_ns(), x, y))

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()


class ManualPositioner(Positioner):
    """The operator places the finger (the paper's rig has no arm): ``ask``
    shows where, and the confirmation becomes an arrival event.

    ``ask(x_mm, y_mm, confirm)`` is supplied by the user interface; it must
    call ``confirm()`` (from any thread) once the finger is in place.
    """

    def __init__(self, source: QueueSource, clock: Clock,
                 ask: Callable[[float, float, Callable[[], None]], None]) -> None:
        self.source, self.clock, self.ask = source, clock, ask

    def move_to(self, x_mm: float, y_mm: float, t_ns: int) -> None:
        self.ask(x_mm, y_mm, lambda: self.source.put(PositionerArrived(self.clock.now_ns(), x_mm, y_mm)))


def open_camera(cfg: Config, clock: Clock) -> Camera:
    c = cfg.camera
    if c.kind == "opencv":
        return OpenCVCamera(c.source or 0, clock, c.width, c.height, c.fps)
    if c.kind == "folder":
        return ImageFolderCamera(c.source, clock, fps=c.fps, loop=True)
    rng = np.random.default_rng(cfg.sim.seed)
    return _PacedSynthetic(SyntheticCamera(Scene.random(rng, c.width, c.height, cfg.sim.shoots,
                                                        cfg.sim.lighting), rng), clock, c.fps)


class _PacedSynthetic(Camera):
    """The synthetic camera in real time (for rigs without a camera)."""

    def __init__(self, cam: Any, clock: Clock, fps: float) -> None:
        self.cam, self.clock, self.period = cam, clock, 1.0 / fps
        self._next = time.monotonic()
        self._stop = threading.Event()

    def read(self, t_ns: int | None = None):
        wait = self._next - time.monotonic()
        if wait > 0 and self._stop.wait(wait):
            return None
        self._next = max(self._next + self.period, time.monotonic())
        return self.cam.read(self.clock.now_ns())

    def close(self) -> None:
        self._stop.set()


def run_live(cfg: Config, log: Path | None, *, finger: Finger | None = None,
             camera: Camera | None = None, positioner_ask: Callable | None = None,
             on_status: Callable[..., None] | None = None,
             status_period_s: float = 0.25, install_signals: bool = True,
             clock: MonotonicClock | None = None, stop_event: threading.Event | None = None,
             recorder_wrap: Callable[[Recorder], Recorder] | None = None,
             pending_signals: tuple[int, ...] = (),
             stage: VisionStage | None = None, overwrite: bool = True) -> tuple[RunResult, int]:
    """Run on real hardware (or the emulator) until done, a fault, or a stop.

    Returns the result and the exit status (0 done, 1 fault, 130/143/129
    SIGINT/SIGTERM/SIGHUP). ``pending_signals``: signals the caller caught
    before this was called; they stop the run as if they came now.
    ``on_status(core, machine, camera)`` is called from the main thread every
    ``status_period_s`` (display only).
    ``finger`` defaults to :class:`~teapluck.drivers.serial_finger.SerialFinger`
    on ``cfg.finger.port``. Raises :class:`LiveError` when it cannot start;
    whatever happens after the start, the finger is left safe and the log is
    finished. ``stage``: the vision stage, if the caller built it (default:
    from ``cfg.vision``).
    """
    clock = clock or MonotonicClock()
    source = QueueSource(clock)
    got: list[int] = []

    def on_signal(signum: int) -> None:
        got.append(signum)
        source.put(StopRequest(clock.now_ns(), signal_name(signum)))

    with on_stop_signals(on_signal) if install_signals else nullcontext():
        for sg in pending_signals:
            on_signal(sg)
        try:
            return _run_live(cfg, log, clock, source, got, finger=finger, camera=camera,
                             positioner_ask=positioner_ask, on_status=on_status,
                             status_period_s=status_period_s, stop_event=stop_event,
                             recorder_wrap=recorder_wrap, stage=stage, overwrite=overwrite)
        except LiveError as e:
            e.signum = got[0] if got else None
            raise


def _run_live(cfg: Config, log: Path | None, clock: MonotonicClock, source: QueueSource, got: list[int], *,
              finger: Finger | None, camera: Camera | None, positioner_ask: Callable | None,
              on_status: Callable[..., None] | None, status_period_s: float,
              stop_event: threading.Event | None,
              recorder_wrap: Callable[[Recorder], Recorder] | None,
              stage: VisionStage | None, overwrite: bool) -> tuple[RunResult, int]:
    # before the finger streams: building a stage may import and compile (numba)
    resolve_vision_model(cfg, real_frames=camera is not None or cfg.camera.kind != "synthetic")
    stage = stage or VisionStage.from_config(cfg.vision)
    if camera is None and cfg.camera.kind == "synthetic":
        # a synthetic scene does not see what the real finger plucks: the
        # camera cannot verify outcomes (recorded in the log's config)
        cfg.control.verify_with_camera = False
    if finger is None:
        finger = SerialFinger(cfg.finger.port, clock, force_limit_n=cfg.control.overforce_n,
                              **cfg.finger.serial_options())
    try:
        finger.connect(source.put)
        try:  # protocol 2: the device stops the clamp; what "auto" became goes into the log
            settle_clamp_stop(cfg.control, int(finger.info.get("protocol", 1)))
        except ConfigError as e:
            raise FingerError(str(e)) from e
        cal = cfg.calibration
        if cal.counts_per_newton > 0:  # the configuration's calibration wins over the device's
            finger.send(SetCalibration(cal.counts_per_newton, cal.zero_counts))
    except FingerError as e:
        finger.close()
        raise LiveError(str(e)) from e
    recorder: Recorder = NullRecorder()
    cam_thread: CameraThread | None = None
    worker: VisionWorker | None = None
    positioner: Positioner | None = None
    try:
        meta = run_metadata(cfg, "live", {"firmware": finger.info, "epoch_ns": clock.epoch_ns,
                                          "calibration": cfg.to_dict()["calibration"]}, stage)
        if log is not None:
            try:
                # a log that cannot be written stops the run like an operator's stop: motors stop, jaws open
                recorder = McapRecorder(log, meta, threaded=True, overwrite=overwrite,
                                        on_error=lambda why: source.put(StopRequest(clock.now_ns(), why)),
                                        **cfg.run.recorder_options())
            except Exception as e:
                raise LiveError(str(e)) from e
        if recorder_wrap is not None:
            recorder = recorder_wrap(recorder)
        try:
            camera = camera or open_camera(cfg, clock)
        except CameraError as e:
            raise LiveError(str(e)) from e
        if cfg.positioner.kind == "manual":
            if positioner_ask is None:
                raise LiveError("positioner.kind = 'manual' needs an operator prompt")
            positioner = ManualPositioner(source, clock, positioner_ask)
        else:
            positioner = TravelPositioner(source, clock, cfg.positioner.speed_mm_s)
        core, machine = assemble(cfg, source, finger, positioner, recorder)
        pipeline = FramePipeline(stage, recorder, cfg.camera.encoding, cfg.camera.jpeg_quality)
        worker = pipeline.vision = VisionWorker(pipeline.analyse, source.put, clock, looking(machine)).start()
        cam_thread = CameraThread(camera, pipeline).start()
        source.put(Start(clock.now_ns()))
        errors: list[BaseException] = []
        # Hand the GIL over every 0.1 ms instead of 5 ms, so a force sample
        # waits less behind the camera and writer threads' Python code.
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, 0.0001))
        # Everything built so far lives for the whole run: move it out of the
        # cyclic collector's way, so a collection pause stays short.
        gc.collect()
        gc.freeze()

        def run_core() -> None:
            try:
                core.run()
            except BaseException as e:  # noqa: BLE001 - reported below, the finger made safe
                errors.append(e)
                core.finish(f"fault: internal error: {e!r}")

        t = threading.Thread(target=run_core, name="core")
        t.start()
        while t.is_alive():
            t.join(timeout=status_period_s)
            if stop_event is not None and stop_event.is_set() and not got:
                got.append(0)
                source.put(StopRequest(clock.now_ns(), "operator"))
            if on_status is not None:
                on_status(core, machine, camera)
        summary = {**machine.summary(), "exit_reason": core.exit_reason, "t_ns": core.now_ns,
                   "counters": finger.counters(), "dropped_frames": getattr(camera, "dropped", 0),
                   "vision": worker.stats()}
        recorder.summary(summary)
        result = RunResult(core.exit_reason, machine.attempts, summary, log, finger.counters())
        if errors:
            raise LiveError(f"the core stopped on an internal error: {errors[0]!r}") from errors[0]
    finally:
        if "switch" in locals():
            sys.setswitchinterval(switch)
            gc.unfreeze()
        finger.close()  # motors stop, grippers open
        if cam_thread is not None:
            cam_thread.close()
        if worker is not None:
            worker.close()
        if positioner is not None:
            positioner.close()
        recorder.close()
    sig = next((s for s in got if s in SIGNAL_EXIT), None)
    status = SIGNAL_EXIT[sig] if sig is not None else (EXIT_FAIL if result.faulted else EXIT_OK)
    return result, status
