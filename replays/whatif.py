"""``--what-if KEY=VALUE ...``: what other parameters would have done on a
recorded run, without re-running the rig.

Two kinds of keys:

* ``vision.*`` -- the vision stage is re-run on every logged camera frame with
  the logged configuration *and* with the changed one, and the detections and
  the chosen target (:func:`teapluck.runtime.machine.choose_target`) are
  compared frame by frame, and for the frames the machine actually chose its
  targets from. Re-running the logged configuration first tells how faithful
  the frames are: PNG frames are lossless, so the logged detections are
  reproduced exactly and the comparison is **exact**; JPEG frames are not the
  pixels the camera saw, so the comparison is **approximate**, and the report
  says how many frames the logged configuration still reproduces.
* force thresholds (``control.clamp_force_n``, ``contact_force_n``,
  ``overforce_n``, ``release_force_n``) -- the recorded force trace is
  re-read: for each window in which the detector is armed (clamp windows from
  ``/machine/transition``, and so on), where it crosses the recorded value
  and where it would have crossed the new one. The trace after the machine
  acted on the recorded value is what *that* machine did (it stopped closing,
  say), so a crossing beyond it is not in the log, and the report says so.

Everything is streamed: any log length in bounded memory.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teapluck.replays.check import load_config
from teapluck.replays.logs import Progress, open_log
from teapluck.runtime.config import Config
from teapluck.runtime.machine import choose_target
from teapluck.vocab.errors import ConfigError, LogError
from teapluck.vocab.targets import Target

# key -> (states in which its detector is armed, how it fires)
FORCE_KEYS: dict[str, tuple[tuple[str, ...], str]] = {
    "clamp_force_n": (("cycle_clamp",), "rising"),
    "contact_force_n": (("cycle_clamp",), "rising"),
    "overforce_n": (("cycle_clamp", "cycle_pull"), "rising"),
    "release_force_n": (("cycle_open",), "settled"),
}
PENDING_FRAMES = 256
NEAR_PX = 2.0  # frames awaiting their detections input


class WhatIfError(ConfigError):
    """A --what-if key or value that cannot be used."""


def parse_overrides(items: list[str]) -> dict[str, dict[str, Any]]:
    """``["vision.t=80", "control.clamp_force_n=3.5"]`` -> nested dict. Values
    are one TOML value (numbers, true/false, quoted strings); a bare word is a
    string."""
    from teapluck.runtime.config import tomllib

    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, eq, val = item.partition("=")
        sec, dot, name = key.strip().partition(".")
        if not eq or not dot or not name:
            raise WhatIfError(f"{item!r}: expected SECTION.KEY=VALUE, e.g. vision.t=80")
        try:
            v = tomllib.loads(f"v = {val.strip()}")["v"]
        except Exception:
            v = val.strip()
        if sec == "control" and name in FORCE_KEYS or sec == "vision":
            out.setdefault(sec, {})[name] = v
        else:
            raise WhatIfError(f"{key}: --what-if re-runs the vision stage (vision.*) or re-reads the force "
                              f"trace ({', '.join('control.' + k for k in FORCE_KEYS)}); other keys change "
                              f"what the machine did, which only a new run can show")
    return out


@dataclass
class VisionReport:
    frames: int = 0
    exact: bool = True
    reproduced: int = 0  # frames whose logged detections the logged config reproduces exactly
    nearly: int = 0  # ... with the same count and the chosen pick within NEAR_PX
    count_changed: int = 0
    logged_targets: int = 0
    new_targets: int = 0
    choice_changed: int = 0
    gained: int = 0  # frames with targets only under the new parameters
    lost: int = 0  # frames with targets only in the log
    missing_frames: int = 0  # detections whose frame is not in the log
    chosen: list[dict[str, Any]] = field(default_factory=list)  # the frames the machine acted on

    @property
    def label(self) -> str:
        return "exact" if self.exact else "approximate (JPEG frames)"


@dataclass
class ForceWindow:
    index: int
    t0_ns: int
    t1_ns: int
    left_on: str
    old_t_ns: int | None
    new_t_ns: int | None
    peak_n: float


@dataclass
class ForceReport:
    key: str
    old: float
    new: float
    windows: list[ForceWindow] = field(default_factory=list)


@dataclass
class WhatIfReport:
    path: Path
    overrides: dict[str, dict[str, Any]]
    vision: VisionReport | None = None
    force: list[ForceReport] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"log": str(self.path), "overrides": self.overrides,
                               "problems": self.problems}
        if self.vision is not None:
            v = self.vision
            out["vision"] = {"label": v.label, **{k: getattr(v, k) for k in (
                "frames", "exact", "reproduced", "nearly", "count_changed", "logged_targets", "new_targets",
                "choice_changed", "gained", "lost", "missing_frames", "chosen")}}
        out["force"] = [{"key": f.key, "old": f.old, "new": f.new, "windows": [w.__dict__ for w in f.windows]}
                        for f in self.force]
        return out


def _targets(ts: Any) -> tuple:
    return tuple(t if isinstance(t, Target) else Target.from_dict(t) for t in ts)


def _choice(ts: tuple) -> Any:
    return choose_target(ts) if ts else None


def what_if(path: str | Path, overrides: dict[str, dict[str, Any]],
            progress: Progress | None = None) -> WhatIfReport:
    """Stream ``path`` once and answer for every override."""
    # OpenCV and the vision models load only for a vision what-if
    import cv2

    from teapluck.vision.stage import VisionStage

    reader = open_log(path)
    meta = reader.metadata
    base, notes = load_config(meta, Path(path), lenient=reader.newer_version)
    new = Config.from_dict(base.to_dict())
    try:
        new.update(overrides, "--what-if")
        new.check()
    except ConfigError as e:
        raise WhatIfError(str(e)) from e
    rep = WhatIfReport(Path(path), overrides, problems=list(notes))
    stages = None
    if "vision" in overrides:
        rep.vision = VisionReport()
        stages = (VisionStage.from_config(base.vision), VisionStage.from_config(new.vision))
    force = [_ForceScan(k, getattr(base.control, k), getattr(new.control, k), base, new)
             for k in overrides.get("control", {})]
    pending: OrderedDict[int, tuple[tuple, tuple]] = OrderedDict()
    acted: dict[int, dict[str, Any]] = {}  # seq of detections -> per-frame comparison
    last_det: dict[str, Any] | None = None
    topics = {"/machine/transition", "/machine/attempt"}
    if stages:
        topics |= {"/camera/image", "/vision/detections"}
    if force:
        topics.add("/finger/force")
    for m in reader.messages(topics, progress=progress):
        d = m.data
        if m.topic == "/finger/force":  # the reader checked its fields (REQUIRED_FIELDS)
            if d["kind"] == "force":
                for f in force:
                    f.sample(d["t_ns"], float(d["newtons"]))  # "nan"/"inf" too
        elif m.topic == "/camera/image" and stages and rep.vision is not None:
            fmt, data, t_ns = d
            t_ns -= reader.time_offset_ns
            if fmt.lower() != "png":
                rep.vision.exact = False
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                rep.problems.append(f"frame at t={t_ns} could not be decoded: skipped")
                continue
            pending[t_ns] = (stages[0](img), stages[1](img))
            while len(pending) > PENDING_FRAMES:
                pending.popitem(last=False)
        elif m.topic == "/vision/detections" and rep.vision is not None:
            last_det = _compare_frame(rep.vision, d, pending.pop(d["frame_t_ns"], None))
        elif m.topic == "/machine/transition":
            for f in force:
                f.transition(d)
            if last_det is not None and d.get("seq") == last_det["seq"] and not d.get("internal"):
                acted[last_det["frame_index"]] = last_det
        elif m.topic == "/machine/attempt" and rep.vision is not None:
            fi = d.get("frame_index")
            if fi in acted:
                rep.vision.chosen.append({"attempt": d.get("attempt"), "outcome": d.get("outcome"),
                                          **{k: v for k, v in acted.pop(fi).items() if k != "seq"}})
    for f in force:
        f.finish()
        rep.force.append(f.report)
    rep.problems += list(reader.problems)
    if rep.vision is not None and rep.vision.frames == 0:
        rep.problems.append("the log has no camera frames with detections: nothing to re-run")
    return rep


def _compare_frame(v: VisionReport, d: dict[str, Any], got: tuple[tuple, tuple] | None) -> dict[str, Any] | None:
    if got is None:
        v.missing_frames += 1
        return None
    base, new = got
    logged = _targets(d.get("targets", []))
    v.frames += 1
    ca, cb = _choice(logged), _choice(base)
    if len(base) == len(logged) and (ca is None) == (cb is None) and (
            ca is None or np.hypot(ca.picking_point[0] - cb.picking_point[0],
                                   ca.picking_point[1] - cb.picking_point[1]) <= NEAR_PX):
        v.nearly += 1
    if base == logged:
        v.reproduced += 1
    else:
        v.exact = False  # even lossless frames may not reproduce (a different vision build)
    # Compare like with like: the logged configuration and the new one on the
    # same pixels (for PNG frames ``base`` is the logged detections).
    logged = base
    v.logged_targets += len(logged)
    v.new_targets += len(new)
    if len(new) != len(logged):
        v.count_changed += 1
    if new and not logged:
        v.gained += 1
    if logged and not new:
        v.lost += 1
    a, b = _choice(logged), _choice(new)
    if a != b:
        v.choice_changed += 1
    shift = None
    if a is not None and b is not None:
        shift = float(np.hypot(a.picking_point[0] - b.picking_point[0], a.picking_point[1] - b.picking_point[1]))
    return {"seq": d.get("seq"), "frame_index": d.get("frame_index"), "logged_targets": len(logged),
            "new_targets": len(new), "logged_pick": list(a.picking_point) if a else None,
            "new_pick": list(b.picking_point) if b else None, "pick_shift_px": shift}


class _ForceScan:
    """Where the force trace crosses the recorded and the new value of one
    threshold, window by window."""

    def __init__(self, key: str, old: float, new: float, base: Config, newcfg: Config) -> None:
        self.states, self.kind = FORCE_KEYS[key]
        self.report = ForceReport(f"control.{key}", float(old), float(new))
        self.count_old = base.control.release_samples
        self.count_new = newcfg.control.release_samples
        self.win: dict[str, Any] | None = None

    def transition(self, d: dict[str, Any]) -> None:
        if d.get("internal"):
            return
        inside = d.get("dest") in self.states
        if self.win is not None and not inside:
            self._close(d["t_ns"], f"{d.get('trigger')} -> {d.get('dest')}")
        elif self.win is None and inside:
            self.win = {"t0": d["t_ns"], "old": None, "new": None, "peak": float("-inf"),
                        "run_old": 0, "run_new": 0}

    def sample(self, t_ns: int, f: float) -> None:
        w = self.win
        if w is None:
            return
        w["peak"] = max(w["peak"], f)
        if self.kind == "rising":
            if w["old"] is None and f >= self.report.old:
                w["old"] = t_ns
            if w["new"] is None and f >= self.report.new:
                w["new"] = t_ns
        else:
            w["run_old"] = w["run_old"] + 1 if abs(f) <= self.report.old else 0
            w["run_new"] = w["run_new"] + 1 if abs(f) <= self.report.new else 0
            if w["old"] is None and w["run_old"] >= self.count_old:
                w["old"] = t_ns
            if w["new"] is None and w["run_new"] >= self.count_new:
                w["new"] = t_ns

    def _close(self, t1: int, why: str) -> None:
        w = self.win
        assert w is not None
        self.report.windows.append(ForceWindow(len(self.report.windows) + 1, w["t0"], t1, why,
                                               w["old"], w["new"], round(w["peak"], 4)))
        self.win = None

    def finish(self) -> None:
        if self.win is not None:
            self._close(self.win["t0"], "end of log")


def format_report(r: WhatIfReport) -> str:
    keys = ", ".join(f"{s}.{k}={v}" for s, kv in r.overrides.items() for k, v in kv.items())
    out = [f"{r.path}: what if {keys}"]
    v = r.vision
    if v is not None:
        out.append(f"  vision ({v.label}): {v.frames} frames re-run; the logged configuration reproduces "
                   f"the logged detections exactly in {v.reproduced}/{v.frames} frames, nearly (same count, "
                   f"chosen pick within {NEAR_PX:g} px) in {v.nearly}/{v.frames}")
        out.append(f"    targets: {v.logged_targets} logged -> {v.new_targets}; count differs in "
                   f"{v.count_changed} frames; chosen target differs in {v.choice_changed}; "
                   f"frames gaining targets {v.gained}, losing all {v.lost}")
        if v.missing_frames:
            out.append(f"    {v.missing_frames} detections had no frame in the log (not compared)")
        for c in v.chosen:
            same = "same target" if c["pick_shift_px"] == 0.0 else (
                "no target" if c["new_pick"] is None else f"pick moves {c['pick_shift_px']:.1f} px")
            out.append(f"    attempt {c['attempt']} ({c['outcome']}, frame {c['frame_index']}): "
                       f"{c['logged_targets']} -> {c['new_targets']} targets, {same}")
    for f in r.force:
        out.append(f"  {f.key} {f.old} -> {f.new} N on the recorded force trace (exact at the sample "
                   f"rate; the trace after the recorded crossing is what the recorded machine did):")
        if not f.windows:
            out.append("    no window in which this detector was armed")
        for w in f.windows:
            def at(t: int | None) -> str:
                return "not reached" if t is None else f"+{(t - w.t0_ns) / 1e6:.1f} ms"
            delta = ""
            if w.old_t_ns is not None and w.new_t_ns is not None:
                delta = f" ({(w.new_t_ns - w.old_t_ns) / 1e6:+.1f} ms)"
            elif w.new_t_ns is None and w.old_t_ns is not None:
                delta = " (beyond the log: the recorded machine acted at the old value)"
            out.append(f"    window {w.index} at t={w.t0_ns / 1e9:.3f} s ({(w.t1_ns - w.t0_ns) / 1e6:.0f} ms, "
                       f"peak {w.peak_n:.3f} N, left on {w.left_on}): recorded {at(w.old_t_ns)}, "
                       f"new {at(w.new_t_ns)}{delta}")
    return "\n".join(out)


__all__ = ["WhatIfError", "WhatIfReport", "format_report", "parse_overrides", "what_if", "LogError"]
