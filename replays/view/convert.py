"""A run log as a Rerun recording.

Entity layout (the contract the tests read back):

* ``camera/image`` -- frames as ``EncodedImage``: the logged JPEG/PNG bytes
  passed through, never decoded (batched with ``send_columns``).
* ``camera/image/targets`` -- detected target boxes; ``camera/image/picks``
  -- picking points (from ``/vision/detections``).
* ``camera/image/mask`` -- the segmentation mask (``SegmentationImage``,
  class 1 = tender leaf, a light magenta fill; class 2 its outline, solid
  magenta, so it shows on green foliage) of the logged configuration's
  vision stage. Decoding and segmenting every 720p frame would cost more
  than the rest of the conversion together, so by default
  (``masks="attempts"``) it is computed lazily, only for the frames the
  machine chose a target from (the frames that matter when looking at an
  attempt), and shown until that attempt ends; ``masks="all"`` does every
  frame (slow), ``"none"`` none.
* ``camera/image/target``, ``camera/image/others``, ``attempts/table``, ``attempts/table5`` and the
  ``attempt`` timeline: :mod:`teapluck.replays.view.attempts`.
* Recording properties (``run``, ``config``) and the start time:
  :mod:`teapluck.replays.view.layout`, which also holds the blueprint.
* ``force/newtons`` -- the clamping force, in bulk with ``send_columns``;
  ``force/clamp_force_n`` and ``force/release_force_n`` -- the thresholds as
  flat lines; ``force/attempts`` -- one marker per attempt (at its peak
  force, coloured by outcome).
* ``motors/<name>`` -- motor positions (steps), in bulk.
* ``machine/state`` -- the state lane (``StateChange``; ``StateConfiguration``
  gives every state a label and a colour).
* ``events`` -- transitions, commands, detector firings, timeouts, operator
  and link events, errors as ``TextLog``; ``attempts`` -- one ``TextLog`` per
  attempt with its outcome.

Timelines: ``run_time`` (the MCAP log time: the core's clock since the start
of the run) everywhere, and ``device_time`` (the device's own clock) on
device data. Rerun reserves the name ``log_time`` for its own wall clock.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teapluck.replays.logs import Progress, decode_image, open_log
from teapluck.replays.view.attempts import Attempts, log_styles
from teapluck.replays.view.bulk import Bulk
from teapluck.replays.view.columns import DETECTIONS_TOPIC, Columns, Detections, TextRows
from teapluck.replays.view.images import FooterIndex, Images
from teapluck.replays.view.layout import send_properties
from teapluck.replays.view.masks import Masks, section
from teapluck.replays.view.style import MASK_FILL, MASK_OUTLINE, OUTCOME_COLOURS, machine_states, state_configuration
from teapluck.replays.view.tuning import arrow_pool_for_conversion, interpreter_tuned
from teapluck.runtime.foxglove import VIEWER_TOPICS
from teapluck.vocab.topics import DEFAULT_INPUT_TOPIC, IMAGE_TOPIC, INPUT_TOPICS, OUTPUT_TOPICS


@dataclass
class ConvertStats:
    messages: int = 0
    force_samples: int = 0
    motor_samples: int = 0
    frames: int = 0
    frames_recorded: int = 0  # fewer than ``frames`` with ``max_fps``
    masks: int = 0
    transitions: int = 0
    attempts: int = 0
    states: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def _t(rec: Any, t_ns: int) -> None:
    import rerun as rr

    rr.set_time("run_time", duration=np.timedelta64(int(t_ns), "ns"), recording=rec)


def _fields(d: dict[str, Any], skip: tuple[str, ...] = ("seq", "t_ns", "kind")) -> str:
    return ", ".join(f"{k}={v}" for k, v in d.items() if k not in skip)


def log_to_rerun(path: str | Path, rec: Any, progress: Progress | None = None,
                 masks: str = "attempts", max_fps: float | None = None,
                 footer: FooterIndex | None = None, properties: bool = True) -> ConvertStats:
    """Stream one log into the recording stream ``rec`` (constant memory:
    bulk series are flushed every :data:`BATCH` samples). ``max_fps``: put
    at most that many frames per second of log time in the recording
    (``stats.frames`` still counts the log's; masks still use every frame).
    ``footer``: when ``rec`` saves to a file with Rerun's footer, that
    file's :class:`FooterIndex` (one per recording, shared by the logs
    saved into it), so the sink's window allows for the index's growth.
    ``properties``: send the log's metadata as the recording's properties
    and start time (:func:`~teapluck.replays.view.layout.send_properties`;
    with several logs in one recording, the caller sends the first's)."""
    if max_fps is not None and not max_fps > 0:
        raise ValueError(f"max_fps: must be > 0, got {max_fps!r}")
    with interpreter_tuned(), arrow_pool_for_conversion():
        return _log_to_rerun(path, rec, progress, masks, max_fps, footer, properties)


def _log_to_rerun(path: str | Path, rec: Any, progress: Progress | None, masks: str,
                  max_fps: float | None, footer: FooterIndex | None, properties: bool = True) -> ConvertStats:
    import rerun as rr

    stats = ConvertStats()
    reader = open_log(path)
    meta = reader.metadata
    offset = reader.time_offset_ns
    cfg = meta.get("config", {}) if isinstance(meta.get("config"), dict) else {}
    ctl = section(cfg, "control")
    if properties:
        send_properties(rec, path, meta)
    known_states = machine_states()
    rr.log("machine/state", state_configuration(known_states), static=True, recording=rec)
    rr.log("force/newtons", rr.SeriesLines(names="clamping force", colors=[0x1E88E5FF]),
           static=True, recording=rec)
    rr.log("force/attempts", rr.SeriesPoints(names="attempt (peak force)", markers="diamond",
                                             marker_sizes=6.0), static=True, recording=rec)
    rr.log("camera/image/mask", rr.AnnotationContext([(0, "background", (0, 0, 0, 0)),
                                                      (1, "tender leaf", MASK_FILL),
                                                      (2, "tender leaf (outline)", MASK_OUTLINE)]),
           static=True, recording=rec)
    log_styles(rec)
    rr.log("camera/image/picks", rr.Points2D.from_fields(colors=[0xFF1744FF], radii=3.0), static=True,
           recording=rec)
    thresholds = {}
    for name, key, colour in (("clamp target", "clamp_force_n", 0xE53935FF),
                              ("release", "release_force_n", 0x43A047FF)):
        if isinstance(ctl.get(key), (int, float)):
            thresholds[key] = float(ctl[key])
            rr.log(f"force/{key}", rr.SeriesLines(names=f"{name} {ctl[key]} N", colors=[colour]),
                   static=True, recording=rec)
    force, motors = Bulk(rec, "force", reader.skip), Bulk(rec, "motors", reader.skip)
    images, dets = Images(rec, max_fps, footer), Detections(rec)
    events, attempts = TextRows(rec, "events"), TextRows(rec, "attempts")
    lazy = Masks(rec, cfg, masks)
    chosen = Attempts(rec, cfg)
    topics_out = {v: k for k, v in OUTPUT_TOPICS.items()}
    seen_states: list[str] = []
    bulk = {INPUT_TOPICS[b.kind]: b for b in (force, motors)}
    bulk_topics = {*bulk, IMAGE_TOPIC, DETECTIONS_TOPIC}
    try:
        # frames and detections come undecoded too: decoding them here rather than on the
        # reader's thread balances the two threads (the reader was the slower one)
        for batch in reader.batches(bulk=bulk_topics, progress=progress, skip=frozenset(VIEWER_TOPICS)):
            for topic, bodies in batch.bulk.items():
                stats.messages += len(bodies)
                if topic in bulk:
                    bulk[topic].extend(bodies)
                elif topic == IMAGE_TOPIC:
                    for body in bodies:
                        try:
                            fmt, data, t_ns = decode_image(body, copy=False)
                            if not len(data) or not fmt:
                                raise ValueError("empty image (no data or no format)")
                        except ValueError as e:
                            reader.skip(topic, None, str(e))
                            continue
                        t_ns -= offset
                        images.add(t_ns, data, fmt)
                        lazy.frame(t_ns, fmt, data)
                        chosen.frame(t_ns, fmt, data)
                        stats.frames += 1
                else:
                    for seq, frame_t, boxes, picks in dets.extend(bodies, reader.skip):
                        lazy.detected(seq, frame_t)
                        chosen.detections(seq, frame_t, boxes, picks)
            for m in batch.messages:
                stats.messages += 1
                d = m.data
                topic = m.topic
                if topic in topics_out:
                    kind = topics_out[topic]
                    t = d["t_ns"]
                    if kind == "transition":
                        stats.transitions += 1
                        if not d.get("internal"):
                            _t(rec, t)
                            rr.log("machine/state", rr.StateChange(state=d["dest"]), recording=rec)
                            if d["dest"] not in seen_states:
                                seen_states.append(d["dest"])
                        lazy.transition(d)
                        events.add(t, f"{d['source']} -> {d['dest']} on {d['trigger']}: {d.get('why', '')}", "INFO")
                    elif kind == "attempt":
                        stats.attempts += 1
                        outcome = str(d.get("outcome"))
                        attempts.add(t, f"attempt {d.get('attempt')}: {outcome}"
                                     + (f" ({d['detail']})" if d.get("detail") else ""),
                                     "INFO" if outcome == "success" else "WARN")
                        peak = d.get("peak_force_n") or d.get("clamp_force_n") or 0.0
                        _t(rec, t)
                        rr.log("force/attempts", rr.Scalars(float(peak)),
                               rr.SeriesPoints(colors=[OUTCOME_COLOURS.get(outcome, 0x212121FF)],
                                               names=f"attempt {d.get('attempt')}: {outcome}"), recording=rec)
                        chosen.attempt(d)
                        if masks == "attempts":  # the chosen frame's mask stays up for the attempt
                            rr.log("camera/image/mask", rr.Clear(recursive=False), recording=rec)
                    elif kind == "error":
                        events.add(t, f"error in {d.get('where')}: {d.get('error')}", "ERROR")
                    else:
                        if kind == "positioner":
                            chosen.positioner(d)
                        events.add(t, f"{kind}: {_fields(d)}", "DEBUG")
                elif topic == DEFAULT_INPUT_TOPIC:
                    events.add(d["t_ns"], f"input {d.get('kind')}: {_fields(d)}",
                               "INFO" if d.get("kind") == "start" else "WARN")
    finally:
        lazy.close()
        images.wait()  # no wait for Rerun's sink left running, whatever ended the loop
    for b in (force, motors, images, dets, events, attempts):
        b.flush()
    images.wait()
    stats.force_samples, stats.motor_samples = force.count, motors.count
    stats.frames_recorded = images.sent
    if force.first_t is not None:
        for key, v in thresholds.items():
            c = Columns(rec, f"force/{key}", False)
            c.add(force.first_t, 0, v)
            c.add(force.last_t, 0, v)
            c.flush()
    extra = [s for s in seen_states if s not in known_states]
    if extra:  # a log with states this machine does not have: label them too
        rr.log("machine/state", state_configuration(known_states + extra), static=True, recording=rec)
    stats.states = seen_states
    stats.masks = lazy.count
    stats.problems = list(reader.problems) + stats.problems + lazy.problems
    return stats
