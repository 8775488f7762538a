"""The replay view's attempts, targets and recording properties, read back
from a saved .rrd."""
from __future__ import annotations

from collections import Counter

import pyarrow as pa

from teapluck.replays.cli import main as replay_main
from teapluck.replays.logs import LogReader
from teapluck.replays.view.attempts import table5_markdown


def _chunks(rrd):
    import rerun.chunk as rc

    for ch in rc.RrdReader(str(rrd)).stream():
        yield ch, ch.to_record_batch()


def test_attempt_timeline_target_and_properties(tmp_path, logs):
    log = logs / "sim_slip.mcap"
    out = tmp_path / "a.rrd"
    assert replay_main(["--save", str(out), "--quiet", str(log)]) == 0
    reader = LogReader(log)
    msgs = list(reader.messages())
    attempts = [m.data for m in msgs if m.topic == "/machine/attempt"]
    on_attempt: Counter = Counter()
    chosen_boxes, props, start = [], {}, None
    for ch, rb in _chunks(out):
        names = rb.schema.names
        if "attempt" in names and not ch.is_static:
            on_attempt[ch.entity_path] += ch.num_rows
        if ch.entity_path == "/camera/image/target" and "attempt" in names:
            half = rb.column("Boxes2D:half_sizes").to_pylist()
            ctr = rb.column("Boxes2D:centers").to_pylist()
            chosen_boxes += [[c[0][0] - h[0][0], c[0][1] - h[0][1], 2 * h[0][0], 2 * h[0][1]]
                             for c, h in zip(ctr, half)]
        if ch.entity_path == "/__properties/run":
            props = {n: rb.column(n).to_pylist()[-1] for n in names}
        if ch.entity_path == "/__properties" and "RecordingInfo:start_time" in names:
            start = rb.column("RecordingInfo:start_time").flatten().cast(pa.int64()).to_pylist()[-1]
    with_target = [a for a in attempts if a["target"]]
    assert on_attempt["/attempts/table"] == on_attempt["/attempts/table5"] == len(attempts)
    assert on_attempt["/camera/image"] == on_attempt["/camera/image/target"] == len(with_target) > 0
    # the highlighted box is the target of each attempt (the machine's own choice)
    assert chosen_boxes == [[float(v) for v in a["target"]["box"]] for a in with_target]
    # properties: the run's metadata; the start time is the run's
    assert props["seed"] in (1, [1]) and start == reader.metadata["epoch_ns"]


def test_table5_markdown():
    md = table5_markdown({"success": 3, "slipping": 1})
    assert "| success | 3 | 75.0 % |" in md and "| slipping | 1 | 25.0 % |" in md and "**4**" in md
    assert "| success | 0 | - |" in table5_markdown({})
