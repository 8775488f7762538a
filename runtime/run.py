"""Assembling a run: drivers, vision, recorder, core and machine.

``run_sim`` is the whole main job on the simulated rig; the CLI
(:mod:`teapluck.runtime.cli`) is a thin layer over it. A run always finishes
its log and leaves the finger safe, whatever ends it.
"""
from __future__ import annotations

import platform
import time
from dataclasses import dataclass, field
from importlib import metadata as _md
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from teapluck.drivers.camera import Frame, SyntheticCamera
from teapluck.drivers.physics import FingerParams, StemDistribution
from teapluck.drivers.scenes import Scene
from teapluck.drivers.sim import PacedSource, SimSource, SimWorld
from teapluck.drivers.sim_faults import LINK_FAULTS, FaultyLink, fault_params
from teapluck.runtime.assemble import assemble, sim_hardware
from teapluck.runtime.config import REAL_FRAMES_MODEL, Config, settle_clamp_stop
from teapluck.runtime.core import Core
from teapluck.runtime.machine import Plucker
from teapluck.runtime.recorder import McapRecorder, NullRecorder, Recorder
from teapluck.runtime.tiles import TileSet
from teapluck.runtime.vision_worker import SimVision
from teapluck.vision.stage import VisionStage
from teapluck.vocab.clock import VirtualClock, ms
from teapluck.vocab.events import Start, StopRequest
from teapluck.vocab.messages import Attempt
from teapluck.vocab.source import EventSource
from teapluck.vocab.targets import Target


def software_version() -> str:
    try:
        return _md.version("teapluck")
    except _md.PackageNotFoundError:  # pragma: no cover - running from a checkout
        return "0+unknown"


@dataclass
class RunResult:
    exit_reason: str
    attempts: list[Attempt]
    summary: dict[str, Any]
    log_path: Path | None = None
    counters: dict[str, int] = field(default_factory=dict)

    @property
    def faulted(self) -> bool:
        return self.exit_reason.startswith("fault")


class FramePipeline:
    """Frame -> record the encoded frame -> offer it to vision.

    Runs on whichever thread delivers frames (the camera's own in a live run,
    the simulation's in a simulated one). Every frame is recorded; vision
    (a :class:`~teapluck.runtime.vision_worker.VisionWorker` or
    :class:`~teapluck.runtime.vision_worker.SimVision`, calling
    :meth:`analyse`) takes the latest frame when it is free and the machine
    is looking (detecting a target, or checking a pluck), and its result
    reaches the core as a Detections event: the core only ever sees
    detections.
    """

    def __init__(self, stage: VisionStage, recorder: Recorder, encoding: str = "jpeg",
                 jpeg_quality: int = 90, vision: Any = None) -> None:
        self.stage, self.recorder = stage, recorder
        self.encoding, self.quality = encoding, jpeg_quality
        self.vision = vision  # has offer(frame)

    def record(self, frame: Frame) -> None:
        ext = ".png" if self.encoding == "png" else ".jpg"
        params = [cv2.IMWRITE_JPEG_QUALITY, self.quality] if ext == ".jpg" else []
        ok, buf = cv2.imencode(ext, frame.image, params)
        if ok:
            self.recorder.frame(frame.index, frame.t_ns, buf.tobytes(), self.encoding)

    def analyse(self, frame: Frame) -> tuple[Target, ...]:
        return self.stage(frame.image)

    def __call__(self, frame: Frame) -> None:
        self.record(frame)
        if self.vision is not None:
            self.vision.offer(frame)


def looking(machine: Any) -> Callable[[], bool]:
    """The machine wants detections only while it detects (or is about to)."""
    return lambda: machine.state in ("idle", "cycle_detect")


def resolve_vision_model(cfg: Config, real_frames: bool) -> None:
    """Turn ``vision.model = "auto"`` into the model for these frames, before
    anything is built or logged (the log records the result): the learned
    model on real frames, the paper rule on the synthetic scenes it was
    designed for (a learned model never saw those cartoons)."""
    if cfg.vision.model == "auto":
        cfg.vision.model = REAL_FRAMES_MODEL if real_frames else "linear"


def run_metadata(cfg: Config, mode: str, extra: dict[str, Any] | None = None,
                 stage: VisionStage | None = None) -> dict[str, Any]:
    """The log's metadata record; with ``stage``, the vision model it runs
    (``vision_model``: kind, name, SHA-256) too."""
    model = {"vision_model": stage.identity} if stage is not None else {}
    return {"config": cfg.to_dict(), "seed": cfg.sim.seed, "mode": mode,
            "software_version": software_version(), "python": platform.python_version(),
            **model, **(extra or {})}


def build_sim(cfg: Config, recorder: Recorder, clock: VirtualClock | None = None,
              stage: VisionStage | None = None, tiles: Any = None):
    """The simulated rig wired to a core and a machine, with the configured
    fault injected (``sim.fault``). Returns (core, machine, source, world);
    the caller runs ``core.run()``. ``source`` is the simulation's own source
    (for interrupts); the core may see it through a fault wrapper.
    ``stage``: the vision stage, if the caller built it already (default:
    from ``cfg.vision``, ``auto`` resolved for the scene). ``tiles``: the real tiles of ``sim.scene``, if the
    caller loaded them (a :class:`~teapluck.runtime.tiles.TileSet`)."""
    rng = np.random.default_rng(cfg.sim.seed)
    cam, sim = cfg.camera, cfg.sim
    if sim.scene:  # real labelled tiles, the first one chosen by the seed
        tiles = tiles or TileSet.load(sim.scene)
        scene: Any = tiles.scene(int(rng.integers(len(tiles))))
    else:
        scene = Scene.random(rng, cam.width, cam.height, sim.shoots, sim.lighting)
    params = FingerParams(steps_per_mm=cfg.control.steps_per_mm,
                          noise_counts=sim.force_noise_n * FingerParams.counts_per_newton)
    params, stems, tol = fault_params(sim.fault, sim.fault_at_s, params, StemDistribution())
    world = SimWorld(rng, scene, params, stems, grip_tolerance_mm=tol, new_bush_below=sim.new_bush_below)
    settle_clamp_stop(cfg.control, sim.protocol)
    finger, positioner = sim_hardware(cfg, world)
    camera = SyntheticCamera(scene, np.random.default_rng(rng.integers(2**63)))
    if stage is None:
        resolve_vision_model(cfg, real_frames=bool(sim.scene))
        stage = VisionStage.from_config(cfg.vision)
    pipeline = FramePipeline(stage, recorder,
                             cam.encoding, cam.jpeg_quality)
    vision = pipeline.vision = SimVision(pipeline.analyse, ms(sim.vision_latency_ms))
    source = SimSource(world, finger, positioner, camera, cam.fps, pipeline, clock, vision)
    core_source: EventSource = source
    core_finger: Any = finger
    if sim.fault in LINK_FAULTS:
        link = FaultyLink(sim.fault, sim.fault_at_s)
        core_source, core_finger = link.source(source), link.finger(finger)
    core, machine = assemble(cfg, core_source, core_finger, positioner, recorder)
    vision.wanted = looking(machine)
    finger.connect(None)
    return core, machine, source, world


def run_sim(cfg: Config, log_path: str | Path | None, *, realtime: bool = False,
            on_source: Callable[[EventSource], None] | None = None,
            metadata: dict[str, Any] | None = None, overwrite: bool = True,
            recorder_wrap: Callable[[Recorder], Recorder] | None = None,
            on_status: Callable[[Core, Plucker], None] | None = None,
            status_period_s: float = 0.25) -> RunResult:
    """Run the plucking machine on the simulated rig until ``run.plucks``
    attempts are done, a fault, or a stop. Virtual time unless ``realtime``.

    ``on_status(core, machine)`` is called at most every ``status_period_s``
    of wall time (display only: it must not change anything)."""
    resolve_vision_model(cfg, real_frames=bool(cfg.sim.scene))
    stage = VisionStage.from_config(cfg.vision)  # before the log starts: it may import and compile (numba)
    settle_clamp_stop(cfg.control, cfg.sim.protocol)  # what "auto" becomes is part of the logged config
    tiles = None
    if cfg.sim.scene:  # before the log starts too: a bad scene is refused, and the frames' size logged
        tiles = TileSet.load(cfg.sim.scene)
        cfg.camera.width, cfg.camera.height = tiles.size
    recorder: Recorder = (McapRecorder(log_path, run_metadata(cfg, "sim", metadata, stage), threaded=realtime,
                                       overwrite=overwrite, **cfg.run.recorder_options())
                          if log_path else NullRecorder())
    mcap = recorder
    if recorder_wrap is not None:
        recorder = recorder_wrap(recorder)
    clock = VirtualClock()
    try:
        core, machine, source, world = build_sim(cfg, recorder, clock, stage, tiles)
        if isinstance(mcap, McapRecorder):  # a log that cannot be written stops the run: motors stop, jaws open
            # (from the writer thread with ``realtime``: the source's interrupt slot, as a signal's stop)
            mcap.on_error = lambda why: setattr(source, "interrupt", StopRequest(max(core.now_ns, source.t_ns), why))
        if realtime:
            core.source = PacedSource(core.source)
        if on_source is not None:
            on_source(source)
        if on_status is not None:
            last = [0.0]

            def tick(ev: Any) -> None:
                now = time.monotonic()
                if now - last[0] >= status_period_s:
                    last[0] = now
                    on_status(core, machine)
            core.add_listener(tick)
        source.inject(Start(0))
        try:
            reason = core.run()
        finally:
            core.finger.close()
            world.finish()
        summary = {**machine.summary(), "exit_reason": reason, "t_ns": core.now_ns,
                   "true_outcomes": [h["outcome"] for h in world.history],
                   "true_counts": dict(sorted(world.true_counts.items()))}
        recorder.summary(summary)
    finally:
        recorder.close()
    return RunResult(reason, machine.attempts, summary, Path(log_path) if log_path else None)
