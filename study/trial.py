"""One Monte Carlo trial: one pluck of one sampled stem by the real controller.

A trial runs the real :class:`~teapluck.runtime.core.Core` and the real
:class:`~teapluck.runtime.machine.Plucker` (``run.plucks = 1``) against the
simulated rig of :mod:`teapluck.drivers.sim` (its world, finger, positioner
and event source), in virtual time. What it leaves out is what a pluck does
not depend on once the target is known: the camera, the vision stage and the
log. The source delivers a single ``Detections`` event with one target at the
stem's picking point instead of rendering and segmenting frames, which is
what makes a trial cost ~15 ms of CPU instead of ~1 s.

:func:`run_trial` is a pure function of ``(seed, params)``: both are plain,
picklable values, so the same function runs in-process, in a process pool,
or on a Ray/Dask cluster (``docs/study.md``). The stem drawn for a seed
depends only on the seed and the stem distribution, never on the controller
settings, so comparisons between designs use common random numbers: design A
and design B meet exactly the same stems.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teapluck.drivers.physics import FingerParams, StemDistribution
from teapluck.drivers.scenes import Scene, Shoot
from teapluck.drivers.sim import SimSource, SimWorld
from teapluck.runtime.assemble import assemble, sim_hardware
from teapluck.runtime.config import Config, ControlConfig, SimConfig, settle_clamp_stop
from teapluck.runtime.core import Core
from teapluck.runtime.machine import Plucker
from teapluck.runtime.recorder import McapRecorder, NullRecorder, Recorder
from teapluck.runtime.run import run_metadata
from teapluck.vocab.clock import ms
from teapluck.vocab.events import Detections, Start
from teapluck.vocab.targets import Target

TRUTH_OUTCOMES = ("success", "clamp_broken", "slipping", "incomplete", "not_plucked", "no_stem")
"""The physical model's outcomes (:attr:`StemState.outcome`): Table 5's four
categories, plus a stem left untouched (a fault stopped the pluck before the
shoot separated or slipped) and a finger that met no stem at all."""

# Where the single shoot of a trial stands (camera px); the positioner starts
# above it, so the approach is the positioner's settle time only. Frames come
# at the configured camera rate (a look costs nothing here).
_PICK_PX = (100.0, 100.0)
_MM_PER_PX = 0.25  # matches the default homography (positioner.homography)


@dataclass(frozen=True)
class TrialParams:
    """Everything a trial depends on besides its seed.

    ``overrides`` are dotted configuration keys (``("control.pull_mm_s",
    12.0)``) applied on top of the fields here, for anything without a field
    of its own. ``finger`` overrides :class:`FingerParams` fields.
    """

    stems: StemDistribution = field(default_factory=StemDistribution)
    # the controller's defaults are the configuration's
    clamp_mode: str = ControlConfig.clamp_mode  # "force" (this paper) | "stroke" (preset stroke, earlier design)
    stroke_gap_mm: float = ControlConfig.stroke_gap_mm
    clamp_force_n: float = ControlConfig.clamp_force_n
    slow_close_mm_s: float = ControlConfig.slow_close_mm_s
    noise_n: float = SimConfig.force_noise_n  # force-sensor white noise, 1 sigma, N
    latency_ms: float = 0.0  # command latency host -> motors
    # the simulated finger's protocol version: 1, the host stops the clamp (the study's
    # figures in docs/study.md); 2, the device does (the guarded close)
    protocol: int = 1
    overrides: tuple[tuple[str, Any], ...] = ()
    finger: tuple[tuple[str, Any], ...] = ()

    def with_(self, **changes: Any) -> "TrialParams":
        """A copy with some fields changed (``stems`` may be given as a dict)."""
        st = changes.pop("stems", None)
        if isinstance(st, dict):
            changes["stems"] = dataclasses.replace(self.stems, **st)
        elif st is not None:
            changes["stems"] = st
        return dataclasses.replace(self, **changes)

    def config(self) -> Config:
        """The controller's configuration for this trial (validated)."""
        cfg = Config()
        cfg.update({"run": {"plucks": 1},
                    "control": {"clamp_mode": self.clamp_mode, "stroke_gap_mm": self.stroke_gap_mm,
                                "clamp_force_n": self.clamp_force_n,
                                "slow_close_mm_s": self.slow_close_mm_s},
                    "sim": {"force_noise_n": self.noise_n, "protocol": self.protocol}}, "trial parameters")
        cfg.set_many(list(self.overrides), "trial overrides")
        cfg.check()
        settle_clamp_stop(cfg.control, cfg.sim.protocol)
        return cfg

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["stems"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["stems"].items()}
        d["overrides"] = {k: v for k, v in self.overrides}
        d["finger"] = {k: v for k, v in self.finger}
        return d


@dataclass(frozen=True)
class TrialResult:
    """What one trial did: the machine's record and the physics' ground truth.

    ``outcome`` is the machine's classification (its attempt record, what a
    real rig would report); ``truth`` is what physically happened to the stem
    (:data:`TRUTH_OUTCOMES`). The study reports Table 5 from ``truth``, as
    the paper counted plucked shoots, and the agreement between the two.
    """

    seed: int
    outcome: str
    truth: str
    diameter_mm: float
    stiffness: float
    strength_n: float
    friction: float
    crush_force_n: float
    placement_error_mm: float
    clamped_at_n: float  # measured when the clamp stopped (the threshold is TrialParams.clamp_force_n)
    peak_force_n: float
    pull_mm: float
    peak_tension_n: float
    slip_mm: float
    t_s: float  # virtual time the attempt took
    events: int
    exit_reason: str
    detail: str

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class _TrialCamera:
    """Stands in for camera + vision: an ideal detector of the world's scene.

    The machine needs a look after each pluck to tell ``success`` from
    ``incomplete`` (is the shoot gone, or is a torn remnant left?); rendering
    and segmenting a frame for that costs ~100x a trial, and vision accuracy
    is not what the study is about (it is Table 2's subject). So each "frame"
    reports every shoot of the current scene as a target, a torn remnant as a
    smaller, less confident one at the same place.
    """

    def __init__(self, scene: Any) -> None:
        self.scene = scene

    def set_scene(self, scene: Any) -> None:
        self.scene = scene

    def read(self, t_ns: int) -> int:
        return t_ns

    def detections(self, t_ns: int) -> Detections:
        return Detections(t_ns, t_ns // 100_000_000, t_ns,
                          tuple(_target(s) for s in self.scene.shoots))


def _target(shoot: Any) -> Target:
    h = int(round(shoot.size * 1.5))
    w = int(round(shoot.size))
    if shoot.remnant:  # only the lower leaf is left
        return Target((int(shoot.x) - w // 2, int(shoot.y), w, h // 2), w * h // 4,
                      (shoot.x, shoot.y + 0.2 * shoot.size), shoot.pick, 0.5)
    return Target((int(shoot.x) - w // 2, int(shoot.y) - h // 2, w, h), w * h // 2,
                  (shoot.x, shoot.y), shoot.pick, 1.0)


def build_trial(seed: int, params: TrialParams,
                recorder: Recorder | None = None) -> tuple[Core, Plucker, Any]:
    """The trial rig wired to a core and a machine, with ``Start`` queued.

    Returns ``(core, machine, world)``; the caller runs ``core.run()``. Used
    by :func:`run_trial` and by :func:`write_trial_log`, so the logged trial
    is the same trial.
    """
    cfg = params.config()
    rng = np.random.default_rng(seed)
    px, py = _PICK_PX
    scene = Scene(640, 480, [Shoot(0, px, py - 15.0, 20.0, 0.0, (px, py))])
    fp = FingerParams(steps_per_mm=cfg.control.steps_per_mm,
                      noise_counts=cfg.sim.force_noise_n * FingerParams.counts_per_newton)
    if params.finger:
        fp = dataclasses.replace(fp, **dict(params.finger))
    world = SimWorld(rng, scene, fp, params.stems, mm_per_px=_MM_PER_PX)
    finger, positioner = sim_hardware(cfg, world, command_latency_ns=ms(params.latency_ms))
    positioner.pos = (px * _MM_PER_PX, py * _MM_PER_PX)
    camera = _TrialCamera(scene)
    source = SimSource(world, finger, positioner, camera, cfg.camera.fps, camera.detections)
    core, machine = assemble(cfg, source, finger, positioner, recorder or NullRecorder())
    finger.connect(None)
    source.inject(Start(0))
    return core, machine, world


def run_trial(seed: int, params: TrialParams) -> TrialResult:
    """One pluck of the stem drawn for ``seed``; a pure function of its inputs."""
    core, machine, world = build_trial(seed, params)
    try:
        reason = core.run()
    finally:
        core.finger.close()
        world.finish()
    return _result(seed, core, machine, world, reason)


def _result(seed: int, core: Core, machine: Plucker, world: Any, reason: str) -> TrialResult:
    st, stem = world.physics.state, world.physics.stem
    s0 = world.stems[0]
    a = machine.attempts[0] if machine.attempts else None
    return TrialResult(
        seed=seed, outcome=a.outcome if a else "none", truth=st.outcome,
        diameter_mm=round(s0.diameter_mm, 6), stiffness=round(s0.stiffness, 6),
        strength_n=round(s0.strength, 6), friction=round(s0.friction, 6),
        crush_force_n=round(s0.crush_force, 6),
        placement_error_mm=round(stem.placement_error_mm if stem else s0.placement_error_mm, 6),
        clamped_at_n=a.clamped_at_n if a else 0.0, peak_force_n=a.peak_force_n if a else 0.0,
        pull_mm=a.pull_mm if a else 0.0, peak_tension_n=round(st.peak_tension, 6),
        slip_mm=round(st.slip_mm, 6), t_s=core.now_ns / 1e9, events=core.seq,
        exit_reason=reason, detail=a.detail if a else "")


def write_trial_log(seed: int, params: TrialParams, path: str | Path) -> TrialResult:
    """Re-run one trial with the real :class:`McapRecorder`; the log replays
    with ``teapluck-replay --check`` like any run's."""
    cfg = params.config()
    cfg.sim.seed = seed  # for the metadata only: a trial draws everything from its seed
    extra = {"trial_seed": seed, "trial_params": params.to_dict()}
    rec = McapRecorder(path, run_metadata(cfg, "study-trial", extra), threaded=False)
    try:
        core, machine, world = build_trial(seed, params, rec)
        try:
            reason = core.run()
        finally:
            core.finger.close()
            world.finish()
        res = _result(seed, core, machine, world, reason)
        rec.summary({**machine.summary(), "exit_reason": reason, "t_ns": core.now_ns,
                     "true_outcomes": [res.truth]})
    finally:
        rec.close()
    return res
