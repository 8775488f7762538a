"""The run's messages again, in schemas other tools know (``docs/log-format.md``,
"Viewer channels").

The teapluck channels are JSON and are the contract that replays read. Foxglove
and Rerun's own MCAP loader understand more of a run when parts of it also go
out in well-known or protobuf schemas, so :class:`ViewerChannels` derives, from
what the recorder already writes:

* ``/camera/annotations`` (``foxglove.ImageAnnotations``): every detection's box,
  picking point and confidence on the frame it was found in;
* ``/camera/target`` (``foxglove.ImageAnnotations``): the target the machine went
  for, from the positioner command to the attempt's end (then an empty message);
* ``/log`` (``foxglove.Log``): transitions, faults, operator and link events,
  errors, attempt outcomes and the run's end;
* ``/plot/force`` and ``/plot/motors`` (protobuf ``teapluck.plot.Force`` and
  ``teapluck.plot.Motors``): the force with its thresholds in every message, and
  the motor positions, which Foxglove plots and Rerun's protobuf decoder reads
  as numbers (JSON reaches Rerun as raw bytes).

Every ``timestamp`` here is ``time_offset_ns + t_ns`` (the run's wall-clock
start plus the core's clock), as are the log times the recorder writes.
"""
from __future__ import annotations

from typing import Any, Iterator

from teapluck.runtime.geometry import CalibrationError, Homography
from teapluck.vocab.events import MOTORS, Detections, Event, ForceSample, MotorStatus
from teapluck.vocab.topics import OUTPUT_TOPICS, SUMMARY_TOPIC

ANNOTATIONS_TOPIC = "/camera/annotations"
TARGET_TOPIC = "/camera/target"
LOG_TOPIC = "/log"
FORCE_PLOT_TOPIC = "/plot/force"
MOTORS_PLOT_TOPIC = "/plot/motors"
VIEWER_TOPICS = (ANNOTATIONS_TOPIC, TARGET_TOPIC, LOG_TOPIC, FORCE_PLOT_TOPIC, MOTORS_PLOT_TOPIC)
FRAME_ID = "camera"

_BOX = (1.0, 0.92, 0.0, 1.0)  # detections: yellow outlines
_PICK = (1.0, 0.09, 0.27, 1.0)  # picking points: red
_CHOSEN = (0.0, 0.9, 1.0, 1.0)  # the target being plucked: cyan, thick
_TEXT_BG = (0.0, 0.0, 0.0, 0.6)
_THRESHOLDS = ("clamp_force_n", "release_force_n", "overforce_n")

Written = tuple[str, int, bytes]
"""(topic, log time offset t_ns, message bytes) of one viewer message."""


def _plot_classes() -> tuple[Any, Any, bytes]:
    """The ``teapluck.plot`` protobuf messages, built from a descriptor here
    (no generated code to keep in step), and their FileDescriptorSets."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

    fdp = descriptor_pb2.FileDescriptorProto(name="teapluck/plot.proto", package="teapluck.plot", syntax="proto3",
                                             dependency=["google/protobuf/timestamp.proto"])
    f = descriptor_pb2.FieldDescriptorProto
    specs = {"Force": [("newtons", f.TYPE_DOUBLE)] + [(k, f.TYPE_DOUBLE) for k in _THRESHOLDS],
             "Motors": [(m, f.TYPE_INT64) for m in MOTORS] + [(f"{m}_moving", f.TYPE_BOOL) for m in MOTORS]}
    for name, fields in specs.items():
        msg = fdp.message_type.add(name=name)
        msg.field.add(name="timestamp", number=1, type=f.TYPE_MESSAGE, label=f.LABEL_OPTIONAL,
                      type_name=".google.protobuf.Timestamp")
        for i, (fname, ftype) in enumerate(fields, start=2):
            msg.field.add(name=fname, number=i, type=ftype, label=f.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    ts_file = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts_file)
    pool.Add(ts_file)
    pool.Add(fdp)
    classes = [message_factory.GetMessageClass(pool.FindMessageTypeByName(f"teapluck.plot.{n}")) for n in specs]
    return classes[0], classes[1], descriptor_pb2.FileDescriptorSet(file=[ts_file, fdp]).SerializeToString()


def _fds(cls: Any) -> bytes:
    from mcap_protobuf.schema import build_file_descriptor_set

    return build_file_descriptor_set(cls).SerializeToString()


class ViewerChannels:
    """Turns the recorder's inputs and outputs into viewer messages.

    ``metadata`` is the run's metadata (the configuration gives the force
    thresholds and the camera-to-positioner homography, with which the chosen
    target is told from the positioner command); ``offset_ns`` is added to
    every ``t_ns`` for the protobuf timestamps. Not thread-safe: the
    recorder calls it from its writer."""

    def __init__(self, metadata: dict[str, Any], offset_ns: int) -> None:
        from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
        from foxglove_schemas_protobuf.Log_pb2 import Log

        self._kinds = {v: k for k, v in OUTPUT_TOPICS.items()}
        self._summary_topic = SUMMARY_TOPIC
        self.offset = int(offset_ns)
        cfg = metadata.get("config") if isinstance(metadata.get("config"), dict) else {}
        ctl = cfg.get("control", {}) if isinstance(cfg.get("control"), dict) else {}
        self.thresholds = {k: float(ctl[k]) for k in _THRESHOLDS if isinstance(ctl.get(k), (int, float))}
        self._homography = homography_from_config(cfg)
        self._Ann, self._Log = ImageAnnotations, Log
        self._Force, self._Motors, plot = _plot_classes()
        self.schemas: dict[str, tuple[str, bytes]] = {
            ANNOTATIONS_TOPIC: ("foxglove.ImageAnnotations", _fds(ImageAnnotations)),
            TARGET_TOPIC: ("foxglove.ImageAnnotations", _fds(ImageAnnotations)),
            LOG_TOPIC: ("foxglove.Log", _fds(Log)),
            FORCE_PLOT_TOPIC: ("teapluck.plot.Force", plot),
            MOTORS_PLOT_TOPIC: ("teapluck.plot.Motors", plot),
        }
        self._dets: dict[int, Detections] = {}  # recent detections inputs by seq (for the chosen target)
        self._chosen = False

    def register(self, writer: Any) -> dict[str, int]:
        """Schemas and channels of the viewer topics on an ``mcap`` writer."""
        ids: dict[str, int] = {}
        schema_ids: dict[str, int] = {}
        for topic, (name, data) in self.schemas.items():
            if name not in schema_ids:
                schema_ids[name] = writer.register_schema(name=name, encoding="protobuf", data=data)
            ids[topic] = writer.register_channel(topic, "protobuf", schema_ids[name])
        return ids

    def derived(self, topic: str, item: tuple) -> Iterator[Written]:
        """The viewer messages for one item the recorder writes (its tags:
        ``input``, ``raw`` output or summary, ``image``)."""
        if item[0] == "input":
            return self.input(item[1], item[2])
        if item[0] == "raw":
            if topic == self._summary_topic:
                return self.summary(item[1])
            kind = self._kinds.get(topic)
            if kind is not None:
                return self.output(kind, item[1])
        return iter(())

    # -- inputs --------------------------------------------------------------
    def input(self, seq: int, ev: Event) -> Iterator[Written]:
        if isinstance(ev, ForceSample):
            m = self._Force(newtons=ev.newtons, **self.thresholds)
            m.timestamp.FromNanoseconds(self.offset + ev.t_ns)
            yield FORCE_PLOT_TOPIC, ev.t_ns, m.SerializeToString()
        elif isinstance(ev, MotorStatus):
            kw: dict[str, Any] = {}
            for name, st in zip(MOTORS, ev.motors):
                kw[name], kw[f"{name}_moving"] = st.position, st.moving
            m = self._Motors(**kw)
            m.timestamp.FromNanoseconds(self.offset + ev.t_ns)
            yield MOTORS_PLOT_TOPIC, ev.t_ns, m.SerializeToString()
        elif isinstance(ev, Detections):
            if ev.targets:
                self._dets[seq] = ev
                while len(self._dets) > 8:
                    del self._dets[next(iter(self._dets))]
            yield ANNOTATIONS_TOPIC, ev.t_ns, self._annotations(ev).SerializeToString()
        elif ev.kind in ("stop", "link_lost", "device_fault"):
            d = ev.to_dict()
            text = ", ".join(f"{k}={v}" for k, v in d.items() if k not in ("t_ns", "kind"))
            yield self._log(ev.t_ns, "WARNING", f"{ev.kind}: {text}" if text else ev.kind, "input")

    def _annotations(self, ev: Detections) -> Any:
        from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

        ann = self._Ann()
        t = self.offset + ev.frame_t_ns
        for tg in ev.targets:
            _box(ann, t, tg.box, _BOX, 2.0)
            p = ann.points.add(type=PointsAnnotation.POINTS, thickness=6.0)
            p.timestamp.FromNanoseconds(t)
            p.points.add(x=float(tg.picking_point[0]), y=float(tg.picking_point[1]))
            _colour(p.outline_color, _PICK)
            _text(ann, t, tg.box[0], tg.box[1] - 2, f"{tg.confidence:.2f}", _BOX)
        return ann

    # -- outputs -------------------------------------------------------------
    def output(self, kind: str, d: dict[str, Any]) -> Iterator[Written]:
        t = int(d["t_ns"])
        if kind == "transition":
            if d.get("internal"):
                return
            dest = str(d.get("dest"))
            level = "ERROR" if dest.startswith("fault") else "INFO"
            yield self._log(t, level, f"{d.get('source')} -> {dest} on {d.get('trigger')}: {d.get('why', '')}",
                            "fault" if level == "ERROR" else "machine")
        elif kind == "positioner":
            chosen = self._choose(d)
            if chosen is not None:
                ev, tg = chosen
                ann = self._Ann()
                ft = self.offset + ev.frame_t_ns
                _box(ann, ft, tg.box, _CHOSEN, 5.0)
                _text(ann, ft, tg.box[0], tg.box[1] + tg.box[3] + 14, "target", _CHOSEN)
                self._chosen = True
                yield TARGET_TOPIC, t, ann.SerializeToString()
        elif kind == "attempt":
            outcome = str(d.get("outcome"))
            detail = f" ({d['detail']})" if d.get("detail") else ""
            yield self._log(t, "INFO" if outcome == "success" else "WARNING",
                            f"attempt {d.get('attempt')}: {outcome}{detail}", "attempt")
            if self._chosen:
                self._chosen = False
                yield TARGET_TOPIC, t, self._Ann().SerializeToString()
        elif kind == "error":
            yield self._log(t, "ERROR", f"error in {d.get('where')}: {d.get('error')}", "host")

    def summary(self, d: dict[str, Any]) -> Iterator[Written]:
        counts = d.get("counts") or {}
        parts = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
        yield self._log(int(d.get("t_ns", 0)), "INFO", f"run ended ({d.get('exit_reason')}): "
                        f"{d.get('attempts')} attempts" + (f": {parts}" if parts else ""), "summary")

    def _choose(self, d: dict[str, Any]) -> tuple[Detections, Any] | None:
        """The detections input that caused this positioner move (same
        ``seq``) and its target whose picking point maps nearest to where the
        positioner was sent."""
        ev = self._dets.get(d.get("seq"))  # type: ignore[arg-type]
        if ev is None:
            return None
        i = nearest_target(self._homography, [tg.picking_point for tg in ev.targets],
                           float(d.get("x_mm", 0.0)), float(d.get("y_mm", 0.0)))
        return None if i is None else (ev, ev.targets[i])

    def _log(self, t_ns: int, level: str, message: str, name: str) -> Written:
        m = self._Log(level=self._Log.Level.Value(level), message=message, name=name)
        m.timestamp.FromNanoseconds(self.offset + t_ns)
        return LOG_TOPIC, t_ns, m.SerializeToString()


def homography_from_config(cfg: dict[str, Any]) -> Any:
    """The configuration's camera-to-positioner homography, or ``None``."""
    try:
        return Homography(cfg["positioner"]["homography"])
    except (KeyError, TypeError, ValueError, CalibrationError):
        return None


def nearest_target(homography: Any, picking_points: Any, x_mm: float, y_mm: float) -> int | None:
    """Index of the picking point (pixels) that ``homography`` maps nearest to
    the positioner's ``(x_mm, y_mm)``: the target the machine chose."""
    if homography is None or not len(picking_points):
        return None
    best, arg = float("inf"), None
    for i, (px, py) in enumerate(picking_points):
        mx, my = homography.apply(float(px), float(py))
        d = (mx - x_mm) ** 2 + (my - y_mm) ** 2
        if d < best:
            best, arg = d, i
    return arg


def _colour(c: Any, rgba: tuple[float, float, float, float]) -> None:
    c.r, c.g, c.b, c.a = rgba


def _box(ann: Any, t: int, box: Any, rgba: tuple[float, float, float, float], thickness: float) -> None:
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

    x, y, w, h = (float(v) for v in box)
    p = ann.points.add(type=PointsAnnotation.LINE_LOOP, thickness=thickness)
    p.timestamp.FromNanoseconds(t)
    for px, py in ((x, y), (x + w, y), (x + w, y + h), (x, y + h)):
        p.points.add(x=px, y=py)
    _colour(p.outline_color, rgba)


def _text(ann: Any, t: int, x: float, y: float, text: str, rgba: tuple[float, float, float, float]) -> None:
    a = ann.texts.add(text=text, font_size=12.0)
    a.timestamp.FromNanoseconds(t)
    a.position.x, a.position.y = float(x), float(y)
    _colour(a.text_color, rgba)
    _colour(a.background_color, _TEXT_BG)
