"""Files that are not teapluck logs: another program's MCAP, a teapluck log
with no messages, a FIFO. Every mode says what is wrong, exits non-zero,
and never hangs."""
from __future__ import annotations

import os
import threading

import pytest

from teapluck.replays.cli import main as replay_main

MODES = (["--check"], ["--summary"], ["--what-if", "control.clamp_force_n=3.5"], ["--save", "{tmp}/o.rrd"])


def _modes(tmp_path):
    return [[a.format(tmp=tmp_path) for a in m] for m in MODES]


def test_another_programs_mcap_is_refused_in_every_mode(tmp_path, capsys):
    from mcap.writer import Writer

    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="someone else")
        sid = w.register_schema("pose", "jsonschema", b"{}")
        ch = w.register_channel("/pose", "json", sid)
        for i in range(100):
            w.add_message(ch, i, b'{"x": 1}', i)
        w.add_metadata("robot", {"name": "other"})
        w.finish()
    for mode in _modes(tmp_path):
        assert replay_main([*mode, str(foreign)]) == 2, mode
        err = capsys.readouterr().err
        assert "not a teapluck log (no teapluck metadata)" in err and "Traceback" not in err, (mode, err)
    assert not (tmp_path / "o.rrd").exists()


def test_a_log_with_metadata_and_no_messages_is_a_warning_and_exit_1(tmp_path, capsys):
    from teapluck.runtime.config import Config
    from teapluck.runtime.recorder import McapRecorder
    from teapluck.runtime.run import run_metadata

    empty = tmp_path / "empty.mcap"
    McapRecorder(empty, run_metadata(Config(), "sim"), threaded=False).close()
    for mode in _modes(tmp_path):
        assert replay_main([*mode, str(empty)]) == 1, mode
        out, err = capsys.readouterr()
        assert "no messages" in err, (mode, out, err)
        assert " OK" not in out


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this platform")
def test_a_fifo_is_refused_without_hanging(tmp_path, capsys):
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    for mode in _modes(tmp_path):
        got: list[int] = []
        t = threading.Thread(target=lambda: got.append(replay_main([*mode, str(fifo)])), daemon=True)
        t.start()
        t.join(20)
        if t.is_alive():  # today's main blocks in open(): give it a writer so the thread ends
            with open(fifo, "wb"):
                pass
            t.join(5)
            pytest.fail(f"{mode}: teapluck-replay hung on a FIFO")
        assert got == [2], mode
        err = capsys.readouterr().err
        assert "not a regular file (a FIFO)" in err, err
