"""--check hardened: the first divergence with the log around it, deadlines,
folders of logs, unknown input kinds."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from simhelpers import rewrite_log

from teapluck.replays.check import check_log
from teapluck.replays.cli import main as replay_main
from teapluck.replays.logs import LogReader


def _first(path: Path, topic: str, pred=lambda d: True) -> dict:
    return next(m.data for m in LogReader(path).messages() if m.topic == topic and pred(m.data))


def test_divergence_shows_inputs_and_outputs_around_it(tmp_path, capsys, logs):
    BASIC = logs / "sim_v1.mcap"  # the host-side stop: its clamp detector is what this edits
    clamp = _first(BASIC, "/core/detector", lambda d: d["trigger"] == "force_reached")
    target = clamp["seq"] - 5
    bad = tmp_path / "bad.mcap"
    assert rewrite_log(BASIC, bad, lambda t, o: {**o, "newtons": 4.5}
                       if t == "/finger/force" and o["seq"] == target else o) == 1
    r = check_log(bad)
    assert r.status == "DIVERGED"
    d = r.divergence
    # the replay's clamp detector fires on the altered sample; the log's did not
    assert d.got[0] == "detector" and d.got[1]["seq"] == target
    assert "does not have" in d.what and f"next output is at input seq {clamp['seq']}" in d.what
    assert d.expected[0] == "detector" and d.expected[1]["seq"] == clamp["seq"]  # what the log did instead
    assert any(io == "in" for io, _, _ in d.before) and d.after, "context on both sides"
    assert d.before[-1][0] == "in" and d.before[-1][2]["seq"] == target  # the input that caused it
    assert d.replayed and d.replayed[0] == d.got
    assert replay_main(["--check", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "DIVERGED" in out and "first divergence" in out and "the log around it" in out
    assert "newtons=4.5" in out and "the replay made instead" in out and ">>" in out


def test_changed_command_field_names_the_field(tmp_path, logs):
    BASIC = logs / "sim_basic.mcap"
    cmd = _first(BASIC, "/finger/command", lambda d: d["name"] == "move_to")
    bad = tmp_path / "cmd.mcap"
    rewrite_log(BASIC, bad, lambda t, o: {**o, "speed": o["speed"] + 1}
                if t == "/finger/command" and o == cmd else o)
    r = check_log(bad)
    assert not r.ok and "speed" in r.divergence.what


def test_logged_timeout_the_replay_did_not_arm(tmp_path, logs):
    log = logs / "sim_clamp_timeout.mcap"
    t = _first(log, "/core/input", lambda d: d["kind"] == "timeout")
    bad = tmp_path / "to.mcap"
    rewrite_log(log, bad, lambda tp, o: {**o, "name": "pull"} if tp == "/core/input" and o == t else o)
    r = check_log(bad)
    assert not r.ok and "timeout 'pull'" in r.divergence.what and "not armed" in r.divergence.what


def test_dropped_timeout_is_a_missed_deadline(tmp_path, logs):
    log = logs / "sim_clamp_timeout.mcap"
    t = _first(log, "/core/input", lambda d: d["kind"] == "timeout")
    bad = tmp_path / "drop.mcap"
    rewrite_log(log, bad, lambda tp, o: None if tp == "/core/input" and o == t else o)
    r = check_log(bad)
    assert not r.ok and f"deadline '{t['name']}'" in r.divergence.what


def test_inputs_after_the_machine_finished(tmp_path, logs):
    BASIC = logs / "sim_basic.mcap"
    """A log whose first force sample is turned into a stop: the replayed
    machine stops at once, while the log carries on."""
    from teapluck.vocab.events import StopRequest

    first_force = _first(BASIC, "/finger/force", lambda d: d["t_ns"] > 300_000_000)
    stopped = tmp_path / "stop.mcap"
    from logmutate import mutate

    def edit(topic, body):
        if topic == "/finger/force" and json.loads(body) == first_force:  # now a stop, on its own channel
            stop = {**StopRequest(first_force["t_ns"], "operator").to_dict(), "seq": first_force["seq"]}
            return "/core/input", json.dumps(stop).encode()
        return body
    mutate(BASIC, stopped, edit)
    r = check_log(stopped)
    assert not r.ok and r.divergence.got is not None and r.divergence.got[1]["seq"] == first_force["seq"]


def test_unknown_input_kind_is_lost_data(tmp_path, logs):
    BASIC = logs / "sim_basic.mcap"
    first = _first(BASIC, "/core/input", lambda d: d["kind"] == "start")
    bad = tmp_path / "kind.mcap"
    rewrite_log(BASIC, bad, lambda t, o: {**o, "kind": "hologram"} if t == "/core/input" and o == first else o)
    r = check_log(bad)
    assert any("hologram" in p for p in r.problems)
    assert not r.passed


def test_check_dir_summary_and_status(tmp_path, capsys, logs):
    BASIC = logs / "sim_v1.mcap"  # the host-side stop: its clamp detector is what this edits
    d = tmp_path / "logs"
    d.mkdir()
    shutil.copy(BASIC, d / "a_good.mcap")
    clamp = _first(BASIC, "/core/detector", lambda x: x["trigger"] == "force_reached")
    rewrite_log(BASIC, d / "b_bad.mcap", lambda t, o: {**o, "value": 0.0}
                if t == "/core/detector" and o == clamp else o)
    (d / "c_junk.mcap").write_bytes(b"not a log at all")
    data = BASIC.read_bytes()
    (d / "d_cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    assert replay_main(["--check", str(d)]) == 1
    out = capsys.readouterr().out
    table = out[out.index("log "):]
    for name, status in (("a_good", "OK"), ("b_bad", "DIVERGED"), ("c_junk", "ERROR"), ("d_cut", "LOST DATA")):
        line = next(line for line in table.splitlines() if line.startswith(name))
        assert f" {status} " in line, line
    assert "4 logs: 1 OK, 3 not" in out
    assert replay_main(["--check", str(d / "a_good.mcap")]) == 0
    empty = tmp_path / "empty"
    empty.mkdir()
    assert replay_main(["--check", str(empty)]) == 2


def test_a_log_recorded_before_a_key_existed_replays_with_the_value_it_ran_with(tmp_path) -> None:
    """The golden logs predate recovery.forget_backoff: their machine ran as if
    it were 1 (every give-up lasted forget_after), so a replay rebuilds them
    with 1, not today's default 2; a log that records the key keeps its own."""
    from teapluck.replays.check import load_config, open_log
    from teapluck.runtime.config import Config

    golden = Path(__file__).resolve().parents[1] / "golden" / "sim_basic.mcap"
    meta = open_log(golden).metadata
    assert "forget_backoff" not in meta["config"]["recovery"]
    cfg, notes = load_config(meta, golden)
    assert cfg.recovery.forget_backoff == 1.0 and notes == [] and Config().recovery.forget_backoff == 2.0
    assert load_config({"config": Config().to_dict()}, tmp_path / "new.mcap")[0].recovery.forget_backoff == 2.0
    assert check_log(golden).passed
