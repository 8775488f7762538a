"""The .rrd written by --save, read back: entity paths, row counts, the state lane."""
from __future__ import annotations

import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

from teapluck.replays.cli import main as replay_main
from teapluck.replays.logfile import LogReader


def _rerun_exe() -> str:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else (shutil.which("rerun") or "rerun")


def test_save_rrd_contents(sim_log, tmp_path):
    import rerun.chunk as rc

    log, res = sim_log()
    out = tmp_path / "a.rrd"
    assert replay_main(["--save", str(out), "--quiet", str(log)]) == 0
    verify = subprocess.run([_rerun_exe(), "rrd", "verify", str(out)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    rows: Counter[str] = Counter()
    states: list[str] = []
    for ch in rc.RrdReader(str(out)).stream():
        rows[ch.entity_path] += ch.num_rows
        if ch.entity_path == "/machine/state" and not ch.is_static:
            rb = ch.to_record_batch()
            col = [n for n in rb.schema.names if n.endswith("StateChange:state")][0]
            states += [v[0] for v in rb.column(col).to_pylist()]
    msgs = list(LogReader(log).messages())
    n_force = sum(m.topic == "/finger/force" for m in msgs)
    n_motor = sum(m.topic == "/finger/motors" for m in msgs)
    n_frames = sum(m.topic == "/camera/image" for m in msgs)
    trans = [m.data["dest"] for m in msgs if m.topic == "/machine/transition" and not m.data["internal"]]
    assert rows["/force/newtons"] >= n_force  # + the static series style row
    assert rows["/force/newtons"] - n_force <= 1
    assert rows["/motors/a_pull"] == n_motor
    assert rows["/camera/image"] == n_frames
    assert rows["/attempts"] == len(res.attempts)
    assert sorted(states) == sorted(trans)


def test_replay_bad_inputs(tmp_path, capsys):
    assert replay_main(["--check", str(tmp_path / "nope.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, not a log")
    assert replay_main(["--check", str(junk)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_truncated_log_recovers_prefix(sim_log, tmp_path, capsys):
    from mcap.reader import make_reader

    log, _ = sim_log()
    with open(log, "rb") as fh:
        summary = make_reader(fh).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 2
    last = chunks[-1]
    data = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: last.chunk_start_offset + last.chunk_length // 2])  # cut inside the last chunk
    expected = sum(1 for m in LogReader(log).messages() if m.log_time < last.message_start_time)
    r = LogReader(cut)
    n = sum(1 for _ in r.messages())
    assert n >= expected > 0  # everything in the intact chunks comes back
    assert r.problems and "truncated" in r.problems[0]
    assert replay_main(["--check", str(cut)]) == 1  # something was lost: non-zero
    err = capsys.readouterr()
    assert "truncated" in err.err
