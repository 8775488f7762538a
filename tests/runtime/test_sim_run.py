"""End to end on the simulated rig: run -> log -> replay check."""
from __future__ import annotations

import json
import re
from pathlib import Path

from simhelpers import rewrite_log, small_config

from teapluck.replays.check import check_log
from teapluck.replays.logs import LogReader
from teapluck.runtime.foxglove import VIEWER_TOPICS
from teapluck.runtime.run import run_sim
from teapluck.vocab.topics import IMAGE_TOPIC, INPUT_TOPICS, OUTPUT_TOPICS, SUMMARY_TOPIC

DOC = Path(__file__).resolve().parents[2] / "docs" / "log-format.md"


def test_run_completes_and_plucks(sim_log):
    path, res = sim_log()
    assert res.exit_reason == "completed 3 attempts"
    assert [a.attempt for a in res.attempts] == [1, 2, 3]
    assert res.summary["counts"]["success"] >= 2
    # the host's classification agrees with the physical model's ground truth
    truth = res.summary["true_outcomes"]
    assert [a.outcome for a in res.attempts] == truth
    for a in res.attempts:
        if a.outcome == "success":
            assert 4.0 <= a.clamped_at_n <= 4.2  # stops at 4 N with a small overshoot


def test_replay_check_passes(sim_log):
    path, _ = sim_log()
    r = check_log(path)
    assert r.ok, r.divergence and r.divergence.describe()
    assert r.inputs > 1000 and r.outputs > 30
    assert r.problems == []


def test_every_documented_channel_has_messages(sim_log):
    path, _ = sim_log()
    doc_topics = set(re.findall(r"`(/[a-z_/]+)`", DOC.read_text()))
    counts: dict[str, int] = {}
    for m in LogReader(path).messages():
        counts[m.topic] = counts.get(m.topic, 0) + 1
    expected = set(INPUT_TOPICS.values()) | set(OUTPUT_TOPICS.values()) | set(VIEWER_TOPICS) | {IMAGE_TOPIC, SUMMARY_TOPIC,
                                                                             "/core/input"}
    assert expected <= doc_topics, "log-format.md must document every channel"
    # /core/error only carries I/O errors, which a healthy run has none of
    missing = [t for t in expected - {"/core/error"} if not counts.get(t)]
    assert missing == []


def test_same_seed_same_payloads(tmp_path):
    cfg = small_config()
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    epoch = {"epoch_ns": 1_765_000_000_123_456_789}  # pinned: the logs are then the same to the byte
    run_sim(cfg, a, metadata=epoch)
    run_sim(small_config(), b, metadata=epoch)
    ma = [(m.topic, m.log_time, m.data) for m in LogReader(a).messages()]
    mb = [(m.topic, m.log_time, m.data) for m in LogReader(b).messages()]
    assert len(ma) == len(mb) and ma == mb
    assert ma[0][1] == epoch["epoch_ns"]  # log times are the run's start plus the core's clock
    other = small_config(sim={"seed": 2})
    c = tmp_path / "c.mcap"
    run_sim(other, c)
    assert [m.data for m in LogReader(c).messages()] != [d for _, _, d in ma]


def test_altered_force_sample_diverges(sim_log, tmp_path):
    path, _ = sim_log()
    # find the sample at which the first clamp stopped, and make an earlier one read 4.5 N
    clamp = next(m.data for m in LogReader(path).messages()
                 if m.topic == "/core/detector" and m.data["trigger"] == "force_reached")
    target_seq = clamp["seq"] - 5
    bad = tmp_path / "bad.mcap"

    def edit(topic: str, obj: dict) -> dict:
        if topic == "/finger/force" and obj["seq"] == target_seq:
            obj = {**obj, "newtons": 4.5}
        return obj

    assert rewrite_log(path, bad, edit) == 1
    r = check_log(bad)
    assert not r.ok
    d = r.divergence
    assert d is not None
    assert d.expected[0] == "detector" and d.got[0] == "detector"
    assert d.got[1]["seq"] == target_seq and d.expected[1]["seq"] == clamp["seq"]
    text = d.describe()
    assert "first divergence" in text and "expected" in text and "got" in text


def test_short_clamp_timeout_faults_makes_safe_and_retries(tmp_path):
    cfg = small_config(timeouts={"clamp_s": 0.05})
    res = run_sim(cfg, tmp_path / "t.mcap")
    assert res.exit_reason == "completed 3 attempts"
    assert [a.outcome for a in res.attempts] == ["fault"] * 3
    assert all("clamp timed out" in a.detail for a in res.attempts)
    assert [a.retry for a in res.attempts] == [0, 1, 2]  # the same target, retried
    msgs = list(LogReader(tmp_path / "t.mcap").messages())
    trans = [m.data for m in msgs if m.topic == "/machine/transition"]
    cmds = [(m.data["seq"], m.data["name"]) for m in msgs if m.topic == "/finger/command"]
    faults = [t for t in trans if t["dest"] == "fault_timeout"]
    assert len(faults) == 3
    for t in faults:  # the safe action comes with the fault transition itself
        assert (t["seq"], "estop") in cmds
    assert check_log(tmp_path / "t.mcap").ok


def test_summary_written(sim_log):
    path, res = sim_log()
    summ = [m.data for m in LogReader(path).messages() if m.topic == SUMMARY_TOPIC]
    assert len(summ) == 1 and summ[0]["counts"] == res.summary["counts"]
    meta = LogReader(path).read_metadata()
    assert meta["seed"] == 1 and meta["config"]["control"]["clamp_force_n"] == 4.0
    assert json.dumps(meta["config"])  # plain data


def test_split_log_parts_are_complete_and_continuous(tmp_path):
    cfg = small_config(run={"split_s": 1.5})
    log = tmp_path / "split.mcap"
    run_sim(cfg, log)
    parts = sorted(tmp_path.glob("split*.mcap"))
    assert len(parts) >= 3 and parts[0].name == "split.mcap" and parts[1].name == "split.part001.mcap"
    seqs: list[int] = []
    for p in parts:
        r = LogReader(p)
        meta = r.read_metadata()
        assert meta["first_part"] == "split.mcap" and "config" in meta
        ms = list(r.messages())
        assert r.complete and not r.problems
        assert ms[-1].log_time - ms[0].log_time <= 1.5e9 + 1e6 or p == parts[-1]
        seqs += [m.data["seq"] for m in ms if m.topic in INPUT_TOPICS.values() or m.topic == "/core/input"]
    assert seqs == list(range(1, len(seqs) + 1))  # the parts in order are the whole run


def test_log_times_are_the_runs_wall_clock_start_plus_the_core_clock(tmp_path):
    """Sim logs carry a real epoch: log times and protobuf timestamps are
    the wall-clock start plus the virtual clock; payloads keep the virtual
    offsets, so two runs differ in their log times only."""
    import time

    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    before = time.time_ns()
    run_sim(small_config(), a)
    run_sim(small_config(), b)
    ra, rb = LogReader(a), LogReader(b)
    ma, mb = list(ra.messages()), list(rb.messages())
    off = ra.time_offset_ns
    assert ra.metadata["epoch_ns"] == off >= before and rb.time_offset_ns > off
    assert all(m.log_time - off == m.data["t_ns"] for m in ma if isinstance(m.data, dict) and "t_ns" in m.data)
    img = next(m for m in ma if m.topic == IMAGE_TOPIC)
    assert img.data[2] == img.log_time >= off  # the frame's timestamp: wall-clock time too
    json_a = [(m.topic, m.log_time - off, m.data) for m in ma if isinstance(m.data, dict)]
    json_b = [(m.topic, m.log_time - rb.time_offset_ns, m.data) for m in mb if isinstance(m.data, dict)]
    assert json_a == json_b
    assert check_log(a).ok and check_log(b).ok
