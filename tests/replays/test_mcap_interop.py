"""A log read by other tools than teapluck's: the viewer channels decoded with
the ``mcap`` package's protobuf support (as Foxglove would), and what Rerun's
own MCAP loader (``rerun mcap convert``) makes of a log, read back."""
from __future__ import annotations

import json
import subprocess
from collections import Counter, defaultdict
from pathlib import Path

import pytest

from teapluck.replays import viewer
from teapluck.replays.logs import LogReader
from teapluck.runtime.foxglove import VIEWER_TOPICS

_2020_NS = 1_577_836_800 * 10**9


def _decoded(log: Path) -> dict[str, list]:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out: dict[str, list] = defaultdict(list)
    with open(log, "rb") as fh:
        r = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _schema, ch, msg, dec in r.iter_decoded_messages(topics=list(VIEWER_TOPICS)):
            out[ch.topic].append((msg.log_time, dec))
    return out


def test_viewer_channels_say_what_the_teapluck_channels_say(logs):
    log = logs / "sim_slip.mcap"
    reader = LogReader(log)
    msgs = list(reader.messages())
    off = reader.time_offset_ns
    assert off > _2020_NS, "a sim log carries the run's wall-clock start"
    dec = _decoded(log)
    # detections -> image annotations on the same frame, box for box
    dets = [m.data for m in msgs if m.topic == "/vision/detections"]
    anns = [a for _, a in dec["/camera/annotations"]]
    assert len(anns) == len(dets) > 0
    for d, a in zip(dets, anns):
        loops = [p for p in a.points if p.type == 2]  # LINE_LOOP
        assert len(loops) == len(d["targets"])
        for tg, p in zip(d["targets"], loops):
            x, y, w, h = tg["box"]
            assert [(q.x, q.y) for q in p.points] == [(x, y), (x + w, y), (x + w, y + h), (x, y + h)]
            assert p.timestamp.ToNanoseconds() == off + d["frame_t_ns"]
    # the chosen target is the attempt's target
    attempts = [m.data for m in msgs if m.topic == "/machine/attempt"]
    chosen = [a for _, a in dec["/camera/target"] if len(a.points)]
    with_target = [a for a in attempts if a["target"]]
    assert len(chosen) == len(with_target) > 0
    for a, c in zip(with_target, chosen):
        x, y, w, h = a["target"]["box"]
        assert (c.points[0].points[0].x, c.points[0].points[2].y) == (x, y + h)
    # transitions, faults and outcomes -> foxglove.Log
    texts = [(lg.level, lg.name, lg.message) for _, lg in dec["/log"]]
    assert any(n == "fault" and lvl == 4 and "fault_slip" in t for lvl, n, t in texts)
    assert sum(n == "attempt" for _, n, _ in texts) == len(attempts)
    # force and thresholds -> numbers at the same times
    force = [m.data for m in msgs if m.topic == "/finger/force"]
    plot = dec["/plot/force"]
    assert [t - off for t, _ in plot] == [f["t_ns"] for f in force]
    assert [p.newtons for _, p in plot] == [f["newtons"] for f in force]
    cfg = reader.metadata["config"]["control"]
    assert {p.clamp_force_n for _, p in plot} == {cfg["clamp_force_n"]}
    motors = [m.data for m in msgs if m.topic == "/finger/motors"]
    assert [p.a_pull for _, p in dec["/plot/motors"]] == [m["motors"][1]["position"] for m in motors]


def _converted(log: Path, out: Path) -> dict[str, dict]:
    """``rerun mcap convert`` of ``log``, read back: per entity its rows,
    column names and the decoded values of a few columns."""
    import rerun.chunk as rc

    done = subprocess.run([viewer.rerun_binary(), "mcap", "convert", str(log), "-o", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    ents: dict[str, dict] = defaultdict(lambda: {"rows": 0, "columns": set(), "values": defaultdict(list)})
    for ch in rc.RrdReader(str(out)).stream():
        rb = ch.to_record_batch()
        e = ents[ch.entity_path]
        e["rows"] += ch.num_rows
        e["columns"] |= set(rb.schema.names)
        for name in rb.schema.names:
            col = rb.column(name)
            if name == "message_log_time":
                import pyarrow as pa

                e["values"][name] += col.cast(pa.int64()).to_pylist()
            elif name in ("TextLog:text", "teapluck.plot.Force:message"):
                e["values"][name] += col.to_pylist()
    return ents


def test_rerun_mcap_convert_shows_camera_log_and_numbers(logs, tmp_path):
    """What Rerun 0.41's loader makes of a log: the camera as images, the
    foxglove.Log channel as a text log, the protobuf plot channels as
    numeric fields (plottable), on wall-clock log times; the JSON channels
    and the image annotations come through undecoded or as plain structs."""
    log = logs / "sim_slip.mcap"
    reader = LogReader(log)
    n = Counter(m.topic for m in reader.messages())
    ents = _converted(log, tmp_path / "conv.rrd")
    cam = ents["/camera/image"]
    assert "EncodedImage:blob" in cam["columns"] and cam["rows"] >= n["/camera/image"]
    lg = ents["/log"]
    assert "TextLog:text" in lg["columns"]
    texts = [t[0] if isinstance(t, list) else t for t in lg["values"]["TextLog:text"]]
    assert len(texts) == n["/log"] and any("fault_slip" in t for t in texts)
    force = ents["/plot/force"]["values"]["teapluck.plot.Force:message"]
    flat = [v[0] if isinstance(v, list) else v for v in force]
    newtons = [m.data["newtons"] for m in reader.messages({"/finger/force"})]
    assert [f["newtons"] for f in flat] == newtons
    assert {f["clamp_force_n"] for f in flat} == {reader.metadata["config"]["control"]["clamp_force_n"]}
    times = ents["/plot/force"]["values"]["message_log_time"]
    assert min(times) >= reader.time_offset_ns > _2020_NS
    # the teapluck channels: raw bytes, the JSON as written
    raw = ents["/machine/transition"]
    assert "McapMessage:data" in raw["columns"] and raw["rows"] >= n["/machine/transition"]


def test_documented_viewer_topics():
    from teapluck.runtime.foxglove import VIEWER_TOPICS

    doc = (Path(__file__).parents[2] / "docs" / "log-format.md").read_text()
    for t in VIEWER_TOPICS:
        assert f"`{t}`" in doc
    layout = json.loads((Path(__file__).parents[2] / "docs" / "foxglove-layout.json").read_text())
    text = json.dumps(layout)
    for t in ("/camera/image", "/camera/annotations", "/camera/target", "/plot/force", "/log", "/machine/transition"):
        assert t in text, f"the Foxglove layout shows {t}"


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__])
