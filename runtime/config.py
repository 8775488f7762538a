"""Configuration: every threshold, speed, timeout, vision parameter, camera and
port in one validated tree.

Read from ``teapluck.toml`` (``tomllib``), overridden by CLI flags, recorded
in every log's metadata, so a replay rebuilds exactly the machine that ran.
Bad input names the key: ``control.clamp_force_n: must be within 3.0..4.0 N
(the paper's window), got 5``.

One file, past the usual length, because it is one thing: the sections, the
checks that span them and their TOML form are the one schema of the tree.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from teapluck.vocab.errors import ConfigError
from teapluck.vocab.faults import FAULTS, HALT_ONLY

CLAMP_STOPS = ("auto", "device", "host")


def settle_clamp_stop(control: "ControlConfig", protocol: int) -> None:
    """Resolve ``control.clamp_stop = "auto"`` for a finger speaking
    ``protocol`` (device stop from version 2 on), before the run records its
    configuration; a replay then rebuilds the same machine. ``"device"`` with
    a version 1 finger is a :class:`ConfigError`."""
    if control.clamp_stop == "auto":
        control.clamp_stop = "device" if protocol >= 2 else "host"
    elif control.clamp_stop == "device" and protocol < 2:
        raise ConfigError(f"control.clamp_stop: 'device' needs a finger speaking protocol 2; "
                          f"this one speaks {protocol} (use 'host' or 'auto')")


@dataclass
class ControlConfig:
    """The control law (paper, 2.2.3) and what a real rig adds to it."""

    clamp_mode: str = "force"  # "force": stop at clamp_force_n (this paper); "stroke": close to
    # stroke_gap_mm whatever the force (the preset-stroke clamp of the authors' earlier design)
    stroke_gap_mm: float = 1.2
    # who stops the clamp at clamp_force_n: "device" (protocol 2's guarded close, in the device's
    # ADC tick), "host" (a STOP sent when the host sees the force), "auto" (device where the
    # finger speaks protocol 2); a run records what "auto" became
    clamp_stop: str = "auto"
    clamp_force_n: float = 4.0  # stop closing here; the paper's 3..4 N window
    contact_force_n: float = 0.3  # switch from fast travel to slow closing
    release_force_n: float = 0.1  # |F| at or below this is "0 N"
    release_samples: int = 20  # ... for this many consecutive samples
    overforce_n: float = 7.0  # fault above this, any phase
    separation_keep_fraction: float = 0.35  # separated once the pull's force rise shrinks to this
    separation_min_rise_n: float = 0.15  # ... of a rise at least this large
    gap_open_mm: float = 6.0  # jaw gap at home (the finger's geometry)
    slow_gap_mm: float = 3.0  # close fast down to this gap, then slowly (> thickest stem)
    fast_close_mm_s: float = 20.0
    slow_close_mm_s: float = 2.0
    pull_mm: float = 8.0
    pull_mm_s: float = 10.0
    open_mm_s: float = 20.0
    home_mm_s: float = 20.0
    steps_per_mm: float = 200.0
    verify_with_camera: bool = True  # tell success from incomplete by looking after the pluck
    tare_when_idle: bool = True  # zero the gauge at start and after every reset (jaws open)

    def check(self) -> None:
        if self.clamp_mode not in ("force", "stroke"):
            raise ConfigError(f"control.clamp_mode: must be 'force' or 'stroke', got {self.clamp_mode!r}")
        _range("control.stroke_gap_mm", self.stroke_gap_mm, 0.0, self.gap_open_mm, "mm")
        if self.clamp_stop not in CLAMP_STOPS:
            raise ConfigError(f"control.clamp_stop: must be one of {', '.join(CLAMP_STOPS)}, "
                              f"got {self.clamp_stop!r}")
        _range("control.clamp_force_n", self.clamp_force_n, 3.0, 4.0, "N (the paper's window)")
        _positive("control.contact_force_n", self.contact_force_n)
        if self.contact_force_n >= self.clamp_force_n:
            raise ConfigError("control.contact_force_n: must be below control.clamp_force_n")
        _positive("control.release_force_n", self.release_force_n)
        _range("control.release_samples", self.release_samples, 1, 10_000, "samples")
        if self.overforce_n <= self.clamp_force_n:
            raise ConfigError("control.overforce_n: must be above control.clamp_force_n")
        _range("control.overforce_n", self.overforce_n, 0.0, 15.0, "N (beyond it the overforce guard is off)")
        _range("control.release_force_n", self.release_force_n, 0.0, 1.0, "N (the force read as 0 N)")
        if not 0 < self.slow_gap_mm < self.gap_open_mm:
            raise ConfigError("control.slow_gap_mm: must be between 0 and control.gap_open_mm")
        _range("control.separation_keep_fraction", self.separation_keep_fraction, 0.0, 0.95, "")
        for k in ("separation_min_rise_n", "fast_close_mm_s",
                  "slow_close_mm_s", "pull_mm", "pull_mm_s", "open_mm_s", "home_mm_s",
                  "steps_per_mm"):
            _positive(f"control.{k}", getattr(self, k))
        if self.slow_close_mm_s > self.fast_close_mm_s:
            raise ConfigError("control.slow_close_mm_s: must not exceed control.fast_close_mm_s")


TIMEOUT_MAX = {"detect_s": 600.0, "approach_s": 600.0, "clamp_s": 60.0, "pull_s": 60.0, "open_s": 60.0,
               "reset_s": 120.0, "sensor_stale_ms": 1000.0, "sensor_stuck_ms": 1000.0}
"""The longest each deadline may be set to: beyond it the watch it keeps
(a stuck clamp, a silent sensor) would in effect be off."""
MAX_CONFIG_BYTES = 1 << 20  # a configuration file is a few kB; a bigger "file" (/dev/zero) is refused


@dataclass
class TimeoutConfig:
    """Per-phase deadlines, seconds (sensor_stale in milliseconds)."""

    detect_s: float = 5.0
    approach_s: float = 10.0
    clamp_s: float = 3.0
    pull_s: float = 3.0
    open_s: float = 2.0
    reset_s: float = 3.0
    sensor_stale_ms: float = 20.0
    # a raw reading repeated to the count this long while the gauge matters is a stuck sensor
    # (a live bridge amplifier's noise never repeats one value for 50 samples)
    sensor_stuck_ms: float = 50.0

    def check(self) -> None:
        for f in dataclasses.fields(self):
            _positive(f"timeouts.{f.name}", getattr(self, f.name))
            unit = "ms" if f.name.endswith("_ms") else "s"
            _range(f"timeouts.{f.name}", getattr(self, f.name), 0, TIMEOUT_MAX[f.name],
                   f"{unit} (a longer deadline would switch the safety off)")
        _range("timeouts.sensor_stuck_ms", self.sensor_stuck_ms, 5.0, 1000.0, "ms")


POLICIES = ("retry", "next", "halt")


@dataclass
class RecoveryConfig:
    """What the machine does after each fault, once the finger is safe.

    ``retry``: home, then try the same target again (at most ``max_retries``
    times, then as ``next``); ``next``: home and move on to another target;
    ``halt``: stay safe and end the run for the operator.
    """

    max_retries: int = 2
    # faults in a row without the finger homing between them before the run halts
    # (a device that never homes would otherwise loop reset -> timeout -> recover forever)
    max_faults_unhomed: int = 3
    overforce: str = "next"
    slip: str = "retry"
    stem_lost: str = "retry"
    timeout: str = "retry"
    link_lost: str = "halt"
    sensor_stale: str = "halt"
    sensor_stuck: str = "halt"
    motor_stall: str = "halt"
    device: str = "halt"
    verify_radius_px: float = 12.0  # a target this close to a plucked one means "still there"
    forget_after: int = 10  # attempts after which a target given up on may be tried again

    def check(self) -> None:
        _range("recovery.max_retries", self.max_retries, 0, 100, "")
        _range("recovery.max_faults_unhomed", self.max_faults_unhomed, 1, 20, "faults")
        for f in FAULTS:
            v = getattr(self, f)
            if v not in POLICIES:
                raise ConfigError(f"recovery.{f}: must be one of {', '.join(POLICIES)}, got {v!r}")
        for f in HALT_ONLY:
            if getattr(self, f) != "halt":
                raise ConfigError(f"recovery.{f}: only 'halt' is safe: the finger's state is unknown")
        _positive("recovery.verify_radius_px", self.verify_radius_px)
        _range("recovery.forget_after", self.forget_after, 1, 1_000_000, "attempts")


REAL_FRAMES_MODEL = "default"
"""What ``vision.model = "auto"`` runs on real frames (a camera, ``--scene``
tiles): the learned shoot-instance model shipped with the package."""


@dataclass
class VisionConfig:
    """Segmentation (Eq. 4 by default) and detection."""

    model: str = "auto"  # auto: the learned model on real frames, the paper rule on synthetic scenes
    x: float = 0.764
    y: float = 0.392
    z: float = -1.157
    t: float = 90.3
    min_area: int = 40
    max_area: int = 200_000
    model_file: str = ""

    def check(self) -> None:
        if self.model not in ("auto", "linear", "file", "default"):
            raise ConfigError(f"vision.model: must be 'auto', 'linear', 'file' or 'default', got {self.model!r}")
        if self.model == "file" and not self.model_file:
            raise ConfigError("vision.model_file: required when vision.model = 'file'")
        if self.min_area < 1 or self.max_area < self.min_area:
            raise ConfigError("vision.min_area/max_area: need 1 <= min_area <= max_area")


@dataclass
class CameraConfig:
    kind: str = "synthetic"  # synthetic | opencv | folder
    source: str = ""  # device index, file, URL or folder
    width: int = 640
    height: int = 480
    fps: float = 10.0
    encoding: str = "jpeg"  # how frames are logged: jpeg | png (lossless)
    jpeg_quality: int = 90

    def check(self) -> None:
        if self.kind not in ("synthetic", "opencv", "folder"):
            raise ConfigError(f"camera.kind: must be synthetic, opencv or folder, got {self.kind!r}")
        _range("camera.width", self.width, 16, 8192, "px")
        _range("camera.height", self.height, 16, 8192, "px")
        _range("camera.fps", self.fps, 0.1, 240, "frames/s")
        if self.encoding not in ("jpeg", "png"):
            raise ConfigError(f"camera.encoding: must be jpeg or png, got {self.encoding!r}")
        _range("camera.jpeg_quality", self.jpeg_quality, 1, 100, "")


@dataclass
class FingerConfig:
    port: str = ""  # device path or pyserial URL; empty = simulated finger
    baudrate: int = 921_600
    force_rate_hz: int = 1000
    # a command unacknowledged after ack_timeout_ms is sent again, at most
    # `retries` times; then it fails (and the machine faults safe)
    ack_timeout_ms: float = 50.0
    retries: int = 5

    def check(self) -> None:
        _range("finger.force_rate_hz", self.force_rate_hz, 10, 2000, "Hz")
        _range("finger.ack_timeout_ms", self.ack_timeout_ms, 1.0, 2000.0, "ms")
        _range("finger.retries", self.retries, 0, 20, "")

    def serial_options(self) -> dict[str, float | int]:
        """The :class:`~teapluck.drivers.serial_finger.SerialFinger` keyword
        arguments these settings give."""
        return {"baudrate": self.baudrate, "force_rate_hz": self.force_rate_hz,
                "ack_timeout_s": self.ack_timeout_ms / 1000.0, "retries": self.retries}


@dataclass
class CalibrationConfig:
    """The force sensor's calibration, as fitted by ``teapluck-rig
    calibrate-force`` and stored on the device too (set-calibration)."""

    counts_per_newton: float = 0.0  # 0: use the device's own calibration
    zero_counts: float = 0.0
    residual_n: float = 0.0  # RMS residual of the fit
    raw_min: int = 0  # raw ADC range seen during calibration
    raw_max: int = 0
    date: str = ""  # ISO 8601

    def check(self) -> None:
        if self.counts_per_newton < 0:
            raise ConfigError("calibration.counts_per_newton: must be >= 0 (0 = device default)")
        if self.raw_max < self.raw_min:
            raise ConfigError("calibration.raw_max: must be >= calibration.raw_min")


@dataclass
class PositionerConfig:
    kind: str = "sim"  # sim | manual
    speed_mm_s: float = 100.0
    # camera pixel -> positioner mm, a planar homography (row-major 3x3)
    homography: list[list[float]] = field(
        default_factory=lambda: [[0.25, 0.0, 0.0], [0.0, 0.25, 0.0], [0.0, 0.0, 1.0]])

    def check(self) -> None:
        if self.kind not in ("sim", "manual"):
            raise ConfigError(f"positioner.kind: must be sim or manual, got {self.kind!r}")
        _positive("positioner.speed_mm_s", self.speed_mm_s)
        h = self.homography
        if len(h) != 3 or any(not isinstance(r, list) or len(r) != 3 for r in h):
            raise ConfigError("positioner.homography: must be a 3x3 list of lists")
        from teapluck.runtime.geometry import CalibrationError, Homography

        try:
            Homography(h)
        except (CalibrationError, TypeError, ValueError) as e:
            raise ConfigError(f"positioner.homography: {e} (singular or not numbers)") from None


SIM_FAULTS = ("none", "overforce", "slip", "stem_lost", "link_lost", "sensor_stale",
              "motor_stall", "stuck_sensor", "offset_drift", "crush")


@dataclass
class SimConfig:
    """The simulated world, and faults to inject into it."""

    seed: int = 1
    shoots: int = 12  # tender shoots in the synthetic scene
    new_bush_below: int = 2  # draw a new scene when fewer shoots than this remain
    force_noise_n: float = 0.01
    lighting: str = "normal"  # normal | strong | shade
    fault: str = "none"  # one of SIM_FAULTS
    fault_at_s: float = 0.0  # when the fault starts (device time)
    vision_latency_ms: float = 0.0  # a frame's detections come this long after it (the model's cost)
    protocol: int = 2  # the simulated finger's protocol version (1: the host stops the clamp)
    scene: str = ""  # labelled real tiles (a folder, or one tile) for the camera; "" = synthetic scenes

    def check(self) -> None:
        if self.protocol not in (1, 2):
            raise ConfigError(f"sim.protocol: must be 1 or 2, got {self.protocol!r}")
        if self.fault not in SIM_FAULTS:
            raise ConfigError(f"sim.fault: must be one of {', '.join(SIM_FAULTS)}, got {self.fault!r}")
        if self.fault_at_s < 0:
            raise ConfigError("sim.fault_at_s: must be >= 0")
        _range("sim.vision_latency_ms", self.vision_latency_ms, 0.0, 5000.0, "ms")
        _range("sim.shoots", self.shoots, 1, 500, "")
        _range("sim.seed", self.seed, 0, (1 << 63) - 1, "(a non-negative integer)")
        if self.force_noise_n < 0:
            raise ConfigError("sim.force_noise_n: must be >= 0")
        if self.lighting not in ("normal", "strong", "shade"):
            raise ConfigError(f"sim.lighting: must be normal, strong or shade, got {self.lighting!r}")


@dataclass
class RunConfig:
    plucks: int = 5
    split_mb: float = 0.0  # continue the log in a new part file at this size (0: never)
    split_s: float = 0.0  # ... or after this much run time (0: never)

    def check(self) -> None:
        _range("run.plucks", self.plucks, 1, 10_000_000, "")
        if self.split_mb < 0 or self.split_s < 0:
            raise ConfigError("run.split_mb / run.split_s: must be >= 0 (0 = do not split)")

    def recorder_options(self) -> dict:
        return {"split_bytes": int(self.split_mb * 1e6) or None,
                "split_ns": int(self.split_s * 1e9) or None}


@dataclass
class Config:
    control: ControlConfig = field(default_factory=ControlConfig)
    timeouts: TimeoutConfig = field(default_factory=TimeoutConfig)
    vision: VisionConfig = field(default_factory=VisionConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    finger: FingerConfig = field(default_factory=FingerConfig)
    positioner: PositionerConfig = field(default_factory=PositionerConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def check(self) -> "Config":
        for f in dataclasses.fields(self):
            getattr(self, f.name).check()
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "config") -> "Config":
        cfg = cls()
        cfg.update(d, where)
        return cfg.check()

    def update(self, d: dict[str, Any], where: str = "config") -> None:
        """Merge a (partial) nested dict in, checking names and types."""
        sections = {f.name: f for f in dataclasses.fields(self)}
        for sec, values in d.items():
            if sec not in sections:
                raise ConfigError(f"{where}: unknown section [{sec}] "
                                  f"(known: {', '.join(sections)})")
            if not isinstance(values, dict):
                raise ConfigError(f"{where}: [{sec}] must be a table")
            obj = getattr(self, sec)
            fields = {f.name: f for f in dataclasses.fields(obj)}
            for key, v in values.items():
                if key not in fields:
                    raise ConfigError(f"{where}: unknown key {sec}.{key} "
                                      f"(known: {', '.join(fields)})")
                setattr(obj, key, _coerce(f"{sec}.{key}", getattr(obj, key), v))

    def set(self, dotted: str, value: Any) -> None:
        sec, _, key = dotted.partition(".")
        self.update({sec: {key: value}}, "command line")

    def to_toml(self) -> str:
        lines: list[str] = []
        for sec, values in self.to_dict().items():
            lines.append(f"[{sec}]")
            for k, v in values.items():
                lines.append(f"{k} = {_toml_value(v)}")
            lines.append("")
        return "\n".join(lines)


def save_config(cfg: Config, path: str | Path) -> None:
    """Write the whole configuration as TOML (atomically: a crash never leaves
    half a file)."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(cfg.to_toml(), encoding="utf-8")
    tmp.replace(p)


def read_toml(path: str | Path, what: str = "configuration file") -> dict[str, Any]:
    """A TOML file as a dict, or a :class:`ConfigError` naming the file."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)  # bounded: /dev/zero is not a configuration
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such {what}") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a {what}") from None
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the {what}: {e.strerror}") from None
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{p}: over {MAX_CONFIG_BYTES >> 20} MB, not a {what}")
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not valid TOML: not UTF-8 text (a binary file?)") from None
    except RecursionError:
        raise ConfigError(f"{p}: not valid TOML: nested too deeply") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None


def load_config(path: str | Path | None) -> Config:
    """Defaults, overlaid with the TOML file at ``path`` if given."""
    if path is None:
        return Config().check()
    return Config.from_dict(read_toml(path), str(path))


def _coerce(key: str, current: Any, v: Any) -> Any:
    if isinstance(current, bool):
        if not isinstance(v, bool):
            raise ConfigError(f"{key}: must be true or false, got {v!r}")
        return v
    if isinstance(current, int):
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and v.is_integer():
                return int(v)
            raise ConfigError(f"{key}: must be an integer, got {v!r}")
        return v
    if isinstance(current, float):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ConfigError(f"{key}: must be a number, got {v!r}")
        try:
            f = float(v)
        except OverflowError:
            f = float("inf")
        if not math.isfinite(f):
            raise ConfigError(f"{key}: must be a finite number, got {v!r}")
        return f
    if isinstance(current, str):
        if not isinstance(v, str):
            raise ConfigError(f"{key}: must be a string, got {v!r}")
        return v
    if isinstance(current, list):
        if not isinstance(v, list):
            raise ConfigError(f"{key}: must be a list, got {v!r}")
        return v
    return v


def _positive(key: str, v: float) -> None:
    if not v > 0:
        raise ConfigError(f"{key}: must be > 0, got {v}")


def _range(key: str, v: float, lo: float, hi: float, unit: str) -> None:
    if not lo <= v <= hi:
        raise ConfigError(f"{key}: must be within {lo}..{hi}{' ' + unit if unit else ''}, got {v}")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)
