"""--summary (Table 5, time per state, attempts per minute, --json) and
--what-if (vision re-run, force threshold crossings)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from teapluck.replays.cli import main as replay_main
from teapluck.replays.logs import LogReader
from teapluck.replays.whatif import WhatIfError, parse_overrides, what_if



def _attempts(log: Path) -> list[dict]:
    return [m.data for m in LogReader(log).messages() if m.topic == "/machine/attempt"]


def test_summary_json_over_several_logs(capsys, logs):
    logs = [logs / "sim_basic.mcap", logs / "sim_slip.mcap"]
    assert replay_main(["--summary", "--json", *map(str, logs)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [d["log"] for d in data["logs"]] == [p.name for p in logs]
    for d, p in zip(data["logs"], logs):
        att = _attempts(p)
        assert d["attempts"] == len(att)
        for o in {a["outcome"] for a in att}:
            assert d["counts"][o] == sum(a["outcome"] == o for a in att)
        assert d["duration_s"] > 0 and d["attempts_per_min"] == pytest.approx(60 * len(att) / d["duration_s"])
        for st in d["phases"].values():
            assert st["p50"] <= st["p90"] and st["n"] >= 1
        assert "cycle_clamp" in d["phases"]
    tot = data["total"]
    assert tot["attempts"] == sum(d["attempts"] for d in data["logs"]) and tot["logs"] == 2
    assert tot["phases"]["cycle_clamp"]["n"] == sum(d["phases"]["cycle_clamp"]["n"] for d in data["logs"])


def test_summary_table(capsys, logs):
    assert replay_main(["--summary", str(logs)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("Table 5") and "clips broken" in out and "attempts/min" in out
    assert "all (" in out and "p50" in out and "p90" in out and "cycle_clamp" in out


def test_what_if_force_threshold(capsys, logs):
    log = logs / "sim_basic.mcap"
    rep = what_if(log, parse_overrides(["control.clamp_force_n=3.5"]))
    (f,) = rep.force
    clamps = [m.data for m in LogReader(log).messages()
              if m.topic == "/machine/transition" and m.data["dest"] == "cycle_clamp"
              and not m.data["internal"]]
    assert len(f.windows) == len(clamps) and f.old == 4.0 and f.new == 3.5
    for w in f.windows:
        if w.left_on.startswith("force_reached"):
            assert w.old_t_ns is not None and w.new_t_ns is not None and w.new_t_ns < w.old_t_ns
    assert replay_main(["--what-if", "control.clamp_force_n=3.5", str(log)]) == 0
    out = capsys.readouterr().out
    assert "control.clamp_force_n 4.0 -> 3.5" in out and "ms" in out


def test_what_if_vision_exact_on_png_approximate_on_jpeg(capsys, logs):
    png = what_if(logs / "sim_png.mcap", parse_overrides(["vision.t=90.3"]))
    v = png.vision
    assert v.label == "exact" and v.frames > 0 and v.reproduced == v.frames
    assert v.count_changed == 0 and v.choice_changed == 0  # unchanged parameters change nothing
    assert [c["attempt"] for c in v.chosen] == [a["attempt"] for a in _attempts(logs / "sim_png.mcap")
                                                if a.get("frame_index") is not None][:len(v.chosen)]
    strict = what_if(logs / "sim_png.mcap", parse_overrides(["vision.min_area=100000"]))
    assert strict.vision.new_targets == 0 and strict.vision.lost > 0
    jpeg = what_if(logs / "sim_basic.mcap", parse_overrides(["vision.t=80"]))
    assert jpeg.vision.label.startswith("approximate")
    assert replay_main(["--what-if", "vision.t=80", "--json", str(logs / "sim_basic.mcap")]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data[0]["vision"]["label"].startswith("approximate")


def test_what_if_rejects_other_keys(capsys, logs):
    with pytest.raises(WhatIfError, match="timeouts.clamp_s"):
        parse_overrides(["timeouts.clamp_s=1"])
    assert replay_main(["--what-if", "control.clamp_force_n=9", str(logs / "sim_basic.mcap")]) == 2
    assert "control.clamp_force_n" in capsys.readouterr().err
    assert replay_main(["--what-if", "oops", str(logs / "sim_basic.mcap")]) == 2


def test_progress_bar_only_after_its_delay(capsys):
    from teapluck.replays.cli import ProgressBar

    quiet = ProgressBar("log", True, delay_s=3600)
    quiet(10, 100)
    quiet.close()
    assert capsys.readouterr().err == ""
    bar = ProgressBar("log", True, delay_s=0)
    bar(50, 100)
    bar(100, 100)
    bar.close()
    err = capsys.readouterr().err
    assert "100%|" in err and "B/s" in err and err.endswith("\n")  # tqdm: count, rate, ETA
