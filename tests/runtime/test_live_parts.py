"""Parts of the live path that need no hardware: positioners, the live Rerun
view, the camera-to-positioner homography."""
from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from simhelpers import small_config

from teapluck.runtime.core import QueueSource
from teapluck.runtime.geometry import CalibrationError, Homography
from teapluck.runtime.live import ManualPositioner, TravelPositioner
from teapluck.vocab.clock import MonotonicClock
from teapluck.vocab.events import PositionerArrived


def test_manual_positioner_confirmation_becomes_an_event():
    clock = MonotonicClock()
    src = QueueSource(clock)
    asked = []
    pos = ManualPositioner(src, clock, lambda x, y, confirm: asked.append((x, y, confirm)))
    pos.move_to(12.5, 40.0, 0)
    assert src.queue.empty() and asked[0][:2] == (12.5, 40.0)
    asked[0][2]()  # the operator presses Enter
    ev = src.queue.get(timeout=1)
    assert isinstance(ev, PositionerArrived) and (ev.x_mm, ev.y_mm) == (12.5, 40.0)


def test_travel_positioner_arrives_and_a_new_move_supersedes():
    clock = MonotonicClock()
    src = QueueSource(clock)
    pos = TravelPositioner(src, clock, speed_mm_s=1000.0)
    pos.move_to(500.0, 0.0, 0)  # 0.55 s
    pos.move_to(1.0, 0.0, 0)  # supersedes: only this one arrives
    ev = src.queue.get(timeout=5)
    assert (ev.x_mm, ev.y_mm) == (1.0, 0.0)
    pos.close()


def test_homography_fit_recovers_mapping_and_rejects_degenerate():
    rng = np.random.default_rng(0)
    true = np.array([[0.25, 0.01, 3.0], [-0.005, 0.26, -2.0], [1e-5, 2e-5, 1.0]])
    px = rng.uniform(0, 640, (8, 2))
    h = Homography(true)
    mm = [h.apply(*p) for p in px]
    fit, rms = Homography.fit(px, mm)
    assert rms < 1e-4
    assert np.allclose(fit.apply(100, 200), h.apply(100, 200))
    with pytest.raises(CalibrationError, match="at least 4"):
        Homography.fit(px[:3], mm[:3])
    line = [(i, 2 * i) for i in range(5)]
    with pytest.raises(CalibrationError, match="collinear"):
        Homography.fit(line, mm[:5])


def test_live_viewer_streams_a_run(tmp_path):
    import rerun as rr
    import rerun.chunk as rc

    from teapluck.runtime.live_view import LiveViewer, TeeRecorder
    from teapluck.runtime.recorder import MemoryRecorder
    from teapluck.runtime.run import run_sim

    rec = rr.RecordingStream("teapluck-test")
    out = tmp_path / "live.rrd"
    rec.save(str(out))
    mem = MemoryRecorder()
    viewer = LiveViewer(rec)
    res = run_sim(small_config(run={"plucks": 1}), None, recorder_wrap=lambda r: TeeRecorder(mem, viewer))
    viewer.close()
    rec.disconnect()  # finish the file sink (writes the .rrd footer)
    rows: Counter[str] = Counter()
    for ch in rc.RrdReader(str(out)).stream():
        rows[ch.entity_path] += ch.num_rows
    assert viewer.dropped == 0
    assert rows["/force/newtons"] > 1000 and rows["/motors/a_pull"] > 10
    assert rows["/machine/state"] == sum(1 for k, d in mem.outputs if k == "transition" and not d["internal"])
    assert rows["/attempts"] == res.summary["attempts"]
