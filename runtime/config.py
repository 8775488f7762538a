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

import copy
import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from teapluck.vocab.errors import ConfigError
from teapluck.vocab.faults import HALT_ONLY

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


def key(default: Any = None, doc: str = "", unit: str = "", lo: float | None = None, hi: float | None = None,
        *, gt: float | None = None, choices: tuple[Any, ...] | None = None, why: str = "",
        rule: str = "", factory: Any = None) -> Any:
    """A configuration key: its default, what it is (``doc``), its unit, and
    the values allowed (``choices``, or ``gt`` < value and ``lo`` <= value <=
    ``hi``; ``why`` says why the range ends there; ``rule`` states a check
    that involves other keys). :meth:`Section.check` enforces the bounds and
    ``--print-config`` writes them beside each key, from this one place."""
    md = {"doc": doc, "unit": unit, "lo": lo, "hi": hi, "gt": gt, "choices": choices, "why": why, "rule": rule}
    if factory is not None:
        return field(default_factory=factory, metadata=md)
    return field(default=default, metadata=md)


def allowed(f: dataclasses.Field) -> str:
    """The values ``f`` may take, in words (for comments and help)."""
    m = f.metadata
    if m.get("choices"):
        return "one of " + ", ".join(str(c) for c in m["choices"])
    gt, lo, hi = m.get("gt"), m.get("lo"), m.get("hi")
    if lo is not None and hi is not None:
        return f"> {gt} and <= {hi}" if gt is not None and lo <= gt else f"{lo}..{hi}"
    return f"> {gt}" if gt is not None else ""


class Section:
    """One ``[section]`` of the configuration, validated on construction and
    on every change: ``cfg.control.clamp_force_n = 12`` raises a
    :class:`ConfigError` naming the key, the value and the allowed range, and
    leaves the section as it was. Several keys that only fit together change
    at once with :meth:`Config.update`."""

    section: ClassVar[str] = ""

    def __post_init__(self) -> None:
        self.check()
        object.__setattr__(self, "_validated", True)

    def __setattr__(self, attr: str, value: Any) -> None:
        if not self.__dict__.get("_validated"):  # the dataclass __init__ filling it in
            object.__setattr__(self, attr, value)
            return
        self.apply({attr: value})

    def apply(self, values: dict[str, Any], where: str = "") -> None:
        """Change several keys together: coerced, checked as a whole, and
        applied only if the section with all of them is valid."""
        fields = {f.name: f for f in dataclasses.fields(self)}
        new = {}
        for k, v in values.items():
            if k not in fields:
                raise ConfigError(f"{where + ': ' if where else ''}unknown key {self.section}.{k} "
                                  f"(known: {', '.join(fields)})")
            new[k] = _coerce(f"{self.section}.{k}", getattr(self, k), v)
        trial = copy.copy(self)
        trial.__dict__.update(new)
        trial.check()
        self.__dict__.update(new)

    def check(self) -> None:
        """Every key within its bounds; sections add the rules that tie keys
        together."""
        for f in dataclasses.fields(self):
            m, v, name = f.metadata, getattr(self, f.name), f"{self.section}.{f.name}"
            if m.get("choices") is not None and v not in m["choices"]:
                c = m["choices"]
                opts = f"{c[0]!r} or {c[1]!r}" if len(c) == 2 else "one of " + ", ".join(map(str, c))
                raise ConfigError(f"{name}: must be {opts}, got {v!r}")
            if m.get("gt") is not None and not v > m["gt"]:
                raise ConfigError(f"{name}: must be > {m['gt']}, got {v}")
            if m.get("lo") is not None and not m["lo"] <= v <= m["hi"]:
                unit = " ".join(x for x in (m["unit"], f"({m['why']})" if m["why"] else "") if x)
                raise ConfigError(f"{name}: must be within {m['lo']}..{m['hi']}{' ' + unit if unit else ''}, "
                                  f"got {v}")


@dataclass
class ControlConfig(Section):
    """The control law (paper, 2.2.3) and what a real rig adds to it."""

    section: ClassVar[str] = "control"
    clamp_mode: str = key("force", "force: stop at clamp_force_n (this paper); stroke: close to stroke_gap_mm "
                          "whatever the force (the authors' earlier preset-stroke clamp)", choices=("force", "stroke"))
    stroke_gap_mm: float = key(1.2, "the jaw gap a stroke clamp closes to", "mm", rule="<= gap_open_mm")
    clamp_stop: str = key("auto", "who stops the clamp at clamp_force_n: device (protocol 2's guarded close), "
                          "host (a STOP sent when the host sees the force), auto (device where the finger "
                          "speaks protocol 2); a run records what auto became", choices=CLAMP_STOPS)
    clamp_force_n: float = key(4.0, "stop closing here", "N", 3.0, 4.0, why="the paper's window")
    contact_force_n: float = key(0.3, "switch from fast travel to slow closing", "N", gt=0,
                                 rule="< clamp_force_n")
    release_force_n: float = key(0.1, "|F| at or below this is 0 N", "N", 0.0, 1.0, gt=0,
                                 why="the force read as 0 N")
    release_samples: int = key(20, "... for this many consecutive samples", "samples", 1, 10_000)
    overforce_n: float = key(7.0, "fault above this, any phase", "N", 0.0, 15.0,
                             why="beyond it the overforce guard is off", rule="> clamp_force_n")
    separation_keep_fraction: float = key(0.35, "separated once the pull's force rise shrinks to this fraction",
                                          "", 0.0, 0.95)
    separation_min_rise_n: float = key(0.15, "... of a rise at least this large", "N", gt=0)
    gap_open_mm: float = key(6.0, "jaw gap at home (the finger's geometry)", "mm")
    slow_gap_mm: float = key(3.0, "close fast down to this gap, then slowly (> thickest stem)", "mm",
                             rule="> 0 and < gap_open_mm")
    fast_close_mm_s: float = key(20.0, "closing speed down to slow_gap_mm", "mm/s", gt=0)
    slow_close_mm_s: float = key(2.0, "closing speed below slow_gap_mm", "mm/s", gt=0,
                                 rule="<= fast_close_mm_s")
    pull_mm: float = key(8.0, "how far the upper pair pulls", "mm", gt=0)
    pull_mm_s: float = key(10.0, "pull speed", "mm/s", gt=0)
    open_mm_s: float = key(20.0, "opening speed", "mm/s", gt=0)
    home_mm_s: float = key(20.0, "homing speed", "mm/s", gt=0)
    steps_per_mm: float = key(200.0, "stepper steps per millimetre", "steps/mm", gt=0)
    verify_with_camera: bool = key(True, "tell success from incomplete by looking after the pluck")
    tare_when_idle: bool = key(True, "zero the gauge at start and after every reset (jaws open)")

    def check(self) -> None:
        super().check()
        if not 0.0 <= self.stroke_gap_mm <= self.gap_open_mm:
            raise ConfigError(f"control.stroke_gap_mm: must be within 0.0..{self.gap_open_mm} mm "
                              f"(control.gap_open_mm), got {self.stroke_gap_mm}")
        if self.contact_force_n >= self.clamp_force_n:
            raise ConfigError("control.contact_force_n: must be below control.clamp_force_n")
        if self.overforce_n <= self.clamp_force_n:
            raise ConfigError("control.overforce_n: must be above control.clamp_force_n")
        if not 0 < self.slow_gap_mm < self.gap_open_mm:
            raise ConfigError("control.slow_gap_mm: must be between 0 and control.gap_open_mm")
        if self.slow_close_mm_s > self.fast_close_mm_s:
            raise ConfigError("control.slow_close_mm_s: must not exceed control.fast_close_mm_s")


TIMEOUT_MAX = {"detect_s": 600.0, "approach_s": 600.0, "clamp_s": 60.0, "pull_s": 60.0, "open_s": 60.0,
               "reset_s": 120.0, "sensor_stale_ms": 1000.0, "sensor_stuck_ms": 1000.0}
"""The longest each deadline may be set to: beyond it the watch it keeps
(a stuck clamp, a silent sensor) would in effect be off."""
MAX_CONFIG_BYTES = 1 << 20  # a configuration file is a few kB; a bigger "file" (/dev/zero) is refused
_OFF = "a longer deadline would switch the safety off"


@dataclass
class TimeoutConfig(Section):
    """Per-phase deadlines, seconds (sensor_stale in milliseconds)."""

    section: ClassVar[str] = "timeouts"
    detect_s: float = key(5.0, "to find a target", "s", 0, TIMEOUT_MAX["detect_s"], gt=0, why=_OFF)
    approach_s: float = key(10.0, "to reach the target", "s", 0, TIMEOUT_MAX["approach_s"], gt=0, why=_OFF)
    clamp_s: float = key(3.0, "to reach the clamping force", "s", 0, TIMEOUT_MAX["clamp_s"], gt=0, why=_OFF)
    pull_s: float = key(3.0, "for the shoot to separate", "s", 0, TIMEOUT_MAX["pull_s"], gt=0, why=_OFF)
    open_s: float = key(2.0, "to open the grippers", "s", 0, TIMEOUT_MAX["open_s"], gt=0, why=_OFF)
    reset_s: float = key(3.0, "to read 0 N and home", "s", 0, TIMEOUT_MAX["reset_s"], gt=0, why=_OFF)
    sensor_stale_ms: float = key(20.0, "no force sample for this long is a stale sensor", "ms", 0,
                                 TIMEOUT_MAX["sensor_stale_ms"], gt=0, why=_OFF)
    sensor_stuck_ms: float = key(50.0, "a raw reading repeated this long while the gauge matters is a stuck "
                                 "sensor (a live bridge amplifier's noise never repeats one value for 50 "
                                 "samples)", "ms", 5.0, TIMEOUT_MAX["sensor_stuck_ms"], gt=0, why=_OFF)


POLICIES = ("retry", "next", "halt")
_HALT = "only 'halt' is safe: the finger's state is unknown"


def _policy(default: str, safe_only: bool = False) -> Any:
    return key(default, "after this fault: retry, next or halt", choices=POLICIES,
               rule=_HALT if safe_only else "")


@dataclass
class RecoveryConfig(Section):
    """What the machine does after each fault, once the finger is safe.

    ``retry``: home, then try the same target again (at most ``max_retries``
    times, then as ``next``); ``next``: home and move on to another target;
    ``halt``: stay safe and end the run for the operator.
    """

    section: ClassVar[str] = "recovery"
    max_retries: int = key(2, "retries of one target before moving on", "", 0, 100)
    max_faults_unhomed: int = key(3, "faults in a row without the finger homing between them before the run "
                                  "halts", "faults", 1, 20)
    overforce: str = _policy("next")
    slip: str = _policy("retry")
    stem_lost: str = _policy("retry")
    timeout: str = _policy("retry")
    link_lost: str = _policy("halt", True)
    sensor_stale: str = _policy("halt", True)
    sensor_stuck: str = _policy("halt", True)
    motor_stall: str = _policy("halt", True)
    device: str = _policy("halt", True)
    verify_radius_px: float = key(12.0, "a target this close to a plucked, retried or given-up one is the same "
                                  "shoot; a larger target's own box sets a wider radius", "px", gt=0)
    forget_after: int = key(10, "attempts after which a target given up on may be tried again", "attempts",
                            1, 1_000_000)
    forget_backoff: float = key(2.0, "each earlier give-up at the same place multiplies forget_after by this "
                                "(1: every give-up lasts forget_after)", "", 1, 100)

    def check(self) -> None:
        super().check()
        for f in HALT_ONLY:
            if getattr(self, f) != "halt":
                raise ConfigError(f"recovery.{f}: {_HALT}")


REAL_FRAMES_MODEL = "default"
"""What ``vision.model = "auto"`` runs on real frames (a camera, ``--scene``
tiles): the learned shoot-instance model shipped with the package."""


@dataclass
class VisionConfig(Section):
    """Segmentation (Eq. 4 by default) and detection."""

    section: ClassVar[str] = "vision"
    model: str = key("auto", "auto: the learned model on real frames, the paper rule (linear) on synthetic "
                     "scenes; default: the learned model; file: vision.model_file",
                     choices=("auto", "linear", "file", "default"))
    x: float = key(0.764, "Eq. 4 weight of R")
    y: float = key(0.392, "Eq. 4 weight of G")
    z: float = key(-1.157, "Eq. 4 weight of B")
    t: float = key(90.3, "Eq. 4 threshold: x R + y G + z B >= t is tender")
    min_area: int = key(40, "smallest shoot kept", "px", rule=">= 1")
    max_area: int = key(200_000, "largest shoot kept", "px", rule=">= min_area")
    model_file: str = key("", "the model file for vision.model = file", rule="required with model = file")

    def check(self) -> None:
        super().check()
        if self.model == "file" and not self.model_file:
            raise ConfigError("vision.model_file: required when vision.model = 'file'")
        if self.min_area < 1 or self.max_area < self.min_area:
            raise ConfigError("vision.min_area/max_area: need 1 <= min_area <= max_area")


@dataclass
class CameraConfig(Section):
    """The camera and how its frames are logged."""

    section: ClassVar[str] = "camera"
    kind: str = key("synthetic", "synthetic | opencv | folder", choices=("synthetic", "opencv", "folder"))
    source: str = key("", "device index, file, URL or folder")
    width: int = key(640, "frame width", "px", 16, 8192)
    height: int = key(480, "frame height", "px", 16, 8192)
    fps: float = key(10.0, "frame rate", "frames/s", 0.1, 240)
    encoding: str = key("jpeg", "how frames are logged: jpeg, or png (lossless)", choices=("jpeg", "png"))
    jpeg_quality: int = key(90, "JPEG quality of logged frames", "", 1, 100)


@dataclass
class FingerConfig(Section):
    """The finger's serial link."""

    section: ClassVar[str] = "finger"
    port: str = key("", "device path or pyserial URL; empty = simulated finger")
    baudrate: int = key(921_600, "serial speed", "baud")
    force_rate_hz: int = key(1000, "force samples per second", "Hz", 10, 2000)
    ack_timeout_ms: float = key(50.0, "a command unacknowledged this long is sent again", "ms", 1.0, 2000.0)
    retries: int = key(5, "... at most this many times; then it fails (and the machine faults safe)", "", 0, 20)

    def serial_options(self) -> dict[str, float | int]:
        """The :class:`~teapluck.drivers.serial_finger.SerialFinger` keyword
        arguments these settings give."""
        return {"baudrate": self.baudrate, "force_rate_hz": self.force_rate_hz,
                "ack_timeout_s": self.ack_timeout_ms / 1000.0, "retries": self.retries}


@dataclass
class CalibrationConfig(Section):
    """The force sensor's calibration, as fitted by ``teapluck-rig
    calibrate-force`` and stored on the device too (set-calibration)."""

    section: ClassVar[str] = "calibration"
    counts_per_newton: float = key(0.0, "gauge gain; 0: use the device's own calibration", "counts/N",
                                   rule=">= 0")
    zero_counts: float = key(0.0, "raw reading at 0 N", "counts")
    residual_n: float = key(0.0, "RMS residual of the fit", "N")
    raw_min: int = key(0, "smallest raw ADC reading seen during calibration", "counts")
    raw_max: int = key(0, "largest raw ADC reading seen during calibration", "counts", rule=">= raw_min")
    date: str = key("", "when it was calibrated (ISO 8601)")

    def check(self) -> None:
        super().check()
        if self.counts_per_newton < 0:
            raise ConfigError("calibration.counts_per_newton: must be >= 0 (0 = device default)")
        if self.raw_max < self.raw_min:
            raise ConfigError("calibration.raw_max: must be >= calibration.raw_min")


@dataclass
class PositionerConfig(Section):
    """What brings the finger to a target."""

    section: ClassVar[str] = "positioner"
    kind: str = key("sim", "sim | manual (the operator places the finger)", choices=("sim", "manual"))
    speed_mm_s: float = key(100.0, "travel speed", "mm/s", gt=0)
    homography: list[list[float]] = key(
        doc="camera pixel -> positioner mm, a planar homography (row-major 3x3, teapluck-rig calibrate-camera)",
        rule="3x3, not singular", factory=lambda: [[0.25, 0.0, 0.0], [0.0, 0.25, 0.0], [0.0, 0.0, 1.0]])

    def check(self) -> None:
        super().check()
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
class SimConfig(Section):
    """The simulated world, and faults to inject into it."""

    section: ClassVar[str] = "sim"
    seed: int = key(1, "seed of the simulated world", "", 0, (1 << 63) - 1, why="a non-negative integer")
    shoots: int = key(12, "tender shoots in the synthetic scene", "", 1, 500)
    new_bush_below: int = key(2, "draw a new scene when fewer shoots than this remain")
    force_noise_n: float = key(0.01, "the gauge's noise, 1 sigma", "N", rule=">= 0")
    lighting: str = key("normal", "the synthetic scene's light", choices=("normal", "strong", "shade"))
    fault: str = key("none", "a fault to inject", choices=SIM_FAULTS)
    fault_at_s: float = key(0.0, "when the fault starts (device time)", "s", rule=">= 0")
    vision_latency_ms: float = key(0.0, "a frame's detections come this long after it (the model's cost)",
                                   "ms", 0.0, 5000.0)
    protocol: int = key(2, "the simulated finger's protocol version (1: the host stops the clamp)",
                        choices=(1, 2))
    scene: str = key("", "labelled real tiles (a folder, or one tile) for the camera; empty = synthetic scenes")

    def check(self) -> None:
        super().check()
        if self.fault_at_s < 0:
            raise ConfigError("sim.fault_at_s: must be >= 0")
        if self.force_noise_n < 0:
            raise ConfigError("sim.force_noise_n: must be >= 0")


@dataclass
class RunConfig(Section):
    """How long a run is and how its log is cut."""

    section: ClassVar[str] = "run"
    plucks: int = key(5, "attempts to make", "", 1, 10_000_000)
    split_mb: float = key(0.0, "continue the log in a new part file at this size (0: never)", "MB", rule=">= 0")
    split_s: float = key(0.0, "... or after this much run time (0: never)", "s", rule=">= 0")

    def check(self) -> None:
        super().check()
        if self.split_mb < 0 or self.split_s < 0:
            raise ConfigError("run.split_mb / run.split_s: must be >= 0 (0 = do not split)")

    def recorder_options(self) -> dict:
        return {"split_bytes": int(self.split_mb * 1e6) or None,
                "split_ns": int(self.split_s * 1e9) or None}


@dataclass
class Config:
    """The whole configuration: one validated :class:`Section` per table."""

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

    def __setattr__(self, attr: str, value: Any) -> None:
        want = self.__dataclass_fields__.get(attr)
        if want is None:
            raise ConfigError(f"unknown section [{attr}] (known: {', '.join(self.__dataclass_fields__)})")
        if type(value).__name__ != want.type:
            raise ConfigError(f"[{attr}]: must be a {want.type}, got {type(value).__name__}")
        object.__setattr__(self, attr, value)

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
        """Merge a (partial) nested dict in, checking names, types and
        ranges; a section's keys change together (or not at all)."""
        sections = {f.name: f for f in dataclasses.fields(self)}
        for sec, values in d.items():
            if sec not in sections:
                raise ConfigError(f"{where}: unknown section [{sec}] "
                                  f"(known: {', '.join(sections)})")
            if not isinstance(values, dict):
                raise ConfigError(f"{where}: [{sec}] must be a table")
            getattr(self, sec).apply(values, where)

    def set(self, dotted: str, value: Any) -> None:
        self.set_many([(dotted, value)])

    def set_many(self, pairs: list[tuple[str, Any]], where: str = "command line") -> None:
        """Dotted ``section.key`` overrides applied together: each section's
        keys change at once, so keys that depend on each other
        (``vision.model=file`` and ``vision.model_file=...``) may come in any
        order."""
        d: dict[str, dict[str, Any]] = {}
        for dotted, value in pairs:
            sec, _, key = dotted.partition(".")
            d.setdefault(sec, {})[key] = value
        self.update(d, where)

    def to_toml(self, comments: bool = False) -> str:
        """The whole configuration as TOML; with ``comments``, each key with
        what it is, its unit and its allowed values."""
        from teapluck.runtime.config_toml import to_toml

        return to_toml(self, comments)


LOGGED_BEFORE: dict[tuple[str, str], Any] = {("recovery", "forget_backoff"): 1.0}
"""Keys added since logs were first written, with the value that reproduces a
log recorded before them: a logged configuration without one ran as if it
had that value (not today's default), so that its replay stays exact."""


def as_logged_before(raw: dict[str, Any]) -> dict[str, Any]:
    """A logged configuration with the keys it predates filled in as
    :data:`LOGGED_BEFORE` says (a copy; the log's own keys are kept)."""
    out = {sec: dict(vals) if isinstance(vals, dict) else vals for sec, vals in raw.items()}
    for (sec, k), v in LOGGED_BEFORE.items():
        if isinstance(out.get(sec), dict) and k not in out[sec]:
            out[sec][k] = v
    return out


def parse_value(text: str) -> Any:
    """A --set value: TOML syntax for one value (numbers, true/false,
    quoted strings); a bare word is taken as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except Exception:
        return text


def parse_sets(items: list[str]) -> list[tuple[str, Any]]:
    """``--set SECTION.KEY=VALUE`` items as (dotted key, value) pairs, for
    :meth:`Config.set_many`; a malformed item raises :class:`ConfigError`."""
    pairs = []
    for item in items:
        key, eq, val = item.partition("=")
        if not eq or "." not in key:
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        pairs.append((key.strip(), parse_value(val.strip())))
    return pairs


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
        return copy.deepcopy(v)  # the section's own, not an alias of the caller's list
    return v
