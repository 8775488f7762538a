"""A run log as a Rerun recording.

Entity layout (the contract the tests read back):

* ``camera/image`` -- frames as ``EncodedImage`` (passed through, never decoded);
  ``camera/image/targets`` -- detected target boxes; ``camera/image/picks`` --
  picking points.
* ``force/newtons`` -- the clamping force, sent in bulk with ``send_columns``.
* ``motors/<name>`` -- motor positions (steps), in bulk.
* ``machine/state`` -- the state lane (``StateChange``).
* ``events`` -- transitions, commands and detector firings as ``TextLog``.
* ``attempts`` -- one marker per attempt with its outcome (``TextLog``).

Timelines: ``run_time`` (the core's clock, as a duration since the start of
the run: the log's log time) everywhere, and ``device_time`` on device data.
(Rerun reserves ``log_time`` for the wall-clock time of logging.)
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from teapluck.runtime.events import MOTORS
from teapluck.runtime.recorder import IMAGE_TOPIC, OUTPUT_TOPICS
from teapluck.replays.logfile import LogReader

BATCH = 20_000  # samples per send_columns call: bounded memory for any log length
STATE_COLOURS = {
    "idle": 0x9E9E9EFF, "cycle_detect": 0x42A5F5FF, "cycle_approach": 0x26C6DAFF,
    "cycle_clamp": 0xFFA726FF, "cycle_pull": 0xAB47BCFF, "cycle_open": 0x66BB6AFF,
    "cycle_reset": 0x8D6E63FF, "fault": 0xEF5350FF, "stopped": 0x616161FF,
}


@dataclass
class ConvertStats:
    messages: int = 0
    force_samples: int = 0
    motor_samples: int = 0
    frames: int = 0
    transitions: int = 0
    attempts: int = 0
    problems: list[str] = field(default_factory=list)


class _Columns:
    """Buffers one scalar series and flushes it with ``send_columns``."""

    def __init__(self, rec: Any, entity: str, device: bool) -> None:
        self.rec, self.entity, self.device = rec, entity, device
        self.t: list[int] = []
        self.dev: list[int] = []
        self.v: list[float] = []

    def add(self, t_ns: int, device_us: int, v: float) -> None:
        self.t.append(t_ns)
        self.dev.append(device_us)
        self.v.append(v)
        if len(self.t) >= BATCH:
            self.flush()

    def flush(self) -> None:
        import rerun as rr

        if not self.t:
            return
        idx = [rr.TimeColumn("run_time", duration=np.asarray(self.t, np.int64).astype("timedelta64[ns]"))]
        if self.device:
            idx.append(rr.TimeColumn("device_time", duration=(np.asarray(self.dev, np.int64) * 1000).astype("timedelta64[ns]")))
        rr.send_columns(self.entity, indexes=idx,
                        columns=rr.Scalars.columns(scalars=np.asarray(self.v, np.float64)),
                        recording=self.rec)
        self.t, self.dev, self.v = [], [], []


def log_to_rerun(path: str | Path, rec: Any, progress: Callable[[int], None] | None = None
                 ) -> ConvertStats:
    """Stream one log into the recording stream ``rec``."""
    import rerun as rr

    stats = ConvertStats()
    reader = LogReader(path)
    meta = reader.read_metadata()
    cfg = meta.get("config", {})
    ctl = cfg.get("control", {})
    rr.log("machine/state", rr.StateConfiguration(
        values=list(STATE_COLOURS), labels=[s.replace("cycle_", "") for s in STATE_COLOURS],
        colors=list(STATE_COLOURS.values())), static=True, recording=rec)
    rr.log("force/newtons", rr.SeriesLines(names="clamping force", colors=[0x1E88E5FF]),
           static=True, recording=rec)
    for name, key, colour in (("clamp target", "clamp_force_n", 0xE53935FF),
                              ("release", "release_force_n", 0x43A047FF)):
        if key in ctl:
            rr.log(f"force/{key}", rr.SeriesLines(names=name, colors=[colour]), static=True, recording=rec)
    force = _Columns(rec, "force/newtons", True)
    motors = {m: _Columns(rec, f"motors/{m}", True) for m in MOTORS}
    thresholds = {k: ctl[k] for k in ("clamp_force_n", "release_force_n") if k in ctl}
    thr_cols = {k: _Columns(rec, f"force/{k}", False) for k in thresholds}
    topics_out = {v: k for k, v in OUTPUT_TOPICS.items()}
    last_t = 0
    for m in reader.messages():
        stats.messages += 1
        if progress is not None and stats.messages % 5000 == 0:
            progress(stats.messages)
        d = m.data
        if m.topic == "/finger/force":
            force.add(d["t_ns"], d["device_us"], d["newtons"])
            stats.force_samples += 1
            if stats.force_samples % 100 == 1:  # the threshold lines need only a few points
                for k, c in thr_cols.items():
                    c.add(d["t_ns"], 0, thresholds[k])
        elif m.topic == "/finger/motors":
            for name, st in zip(MOTORS, d["motors"]):
                motors[name].add(d["t_ns"], d["device_us"], float(st["position"]))
            stats.motor_samples += 1
        elif m.topic == IMAGE_TOPIC:
            fmt, data, t_ns = d
            rr.set_time("run_time", duration=t_ns / 1e9, recording=rec)
            rr.log("camera/image", rr.EncodedImage(contents=data, media_type=_media(fmt)), recording=rec)
            stats.frames += 1
        elif m.topic == "/vision/detections":
            rr.set_time("run_time", duration=d["frame_t_ns"] / 1e9, recording=rec)
            boxes = [t["box"] for t in d["targets"]]
            rr.log("camera/image/targets", rr.Boxes2D(array=np.asarray(boxes, np.float32).reshape(-1, 4),
                                                      array_format=rr.Box2DFormat.XYWH),
                   recording=rec)
            picks = [t["picking_point"] for t in d["targets"]]
            rr.log("camera/image/picks", rr.Points2D(np.asarray(picks, np.float32).reshape(-1, 2),
                                                     radii=3.0, colors=[0xFF1744FF]), recording=rec)
        elif m.topic in topics_out:
            kind = topics_out[m.topic]
            rr.set_time("run_time", duration=d["t_ns"] / 1e9, recording=rec)
            last_t = d["t_ns"]
            if kind == "transition":
                stats.transitions += 1
                if not d.get("internal"):
                    rr.log("machine/state", rr.StateChange(state=d["dest"]), recording=rec)
                rr.log("events", rr.TextLog(f"{d['source']} -> {d['dest']} on {d['trigger']}: {d['why']}",
                                            level="INFO"), recording=rec)
            elif kind == "attempt":
                stats.attempts += 1
                level = "INFO" if d["outcome"] == "success" else "WARN"
                rr.log("attempts", rr.TextLog(f"attempt {d['attempt']}: {d['outcome']}", level=level),
                       recording=rec)
            elif kind == "error":
                rr.log("events", rr.TextLog(f"error in {d['where']}: {d['error']}", level="ERROR"),
                       recording=rec)
            else:
                rr.log("events", rr.TextLog(f"{kind}: " + ", ".join(
                    f"{k}={v}" for k, v in d.items() if k not in ("seq", "t_ns")), level="DEBUG"),
                    recording=rec)
        elif m.topic == "/core/input" and d.get("kind") in ("timeout", "stop", "link_lost", "device_fault"):
            rr.set_time("run_time", duration=d["t_ns"] / 1e9, recording=rec)
            rr.log("events", rr.TextLog(f"input {d['kind']}: " + ", ".join(
                f"{k}={v}" for k, v in d.items() if k not in ("seq", "t_ns", "kind")), level="WARN"),
                recording=rec)
    force.flush()
    for c in list(motors.values()) + list(thr_cols.values()):
        c.flush()
    stats.problems = list(reader.problems)
    return stats


def _media(fmt: str) -> str:
    return {"jpeg": "image/jpeg", "jpg": "image/jpeg", "png": "image/png"}.get(fmt.lower(), f"image/{fmt}")


def blueprint() -> Any:
    """The default layout: image with overlays, force with thresholds, motors,
    the state lane, and the event log."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera/image", name="camera"),
                rrb.TextLogView(origin="events", name="events"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="force", name="force (N)"),
                rrb.TimeSeriesView(origin="motors", name="motor positions (steps)"),
                rrb.TextLogView(origin="attempts", name="attempts"),
            ),
        ),
        collapse_panels=True,
    )
