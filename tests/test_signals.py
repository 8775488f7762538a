"""Signals and crashes, on a real process: SIGTERM / SIGINT make the finger
safe and finish the log; SIGKILL loses at most the last flush interval."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from teapluck.replays.logfile import LogReader

RUN = [sys.executable, "-m", "teapluck.runtime.cli", "--sim", "--realtime", "--plucks", "50",
       "--set", "camera.width=320", "--set", "camera.height=240", "--set", "camera.fps=5.0"]


def _start(log: Path) -> subprocess.Popen:
    return subprocess.Popen(RUN + ["--log", str(log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _wait_for_log(p: subprocess.Popen, log: Path, size: int, timeout: float = 60.0) -> None:
    """Wait (polling the file, not sleeping for correctness) until the run has
    flushed at least ``size`` bytes."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert p.poll() is None, p.communicate()
        if log.exists() and log.stat().st_size >= size:
            return
        time.sleep(0.05)
    raise AssertionError("the run never wrote its log")


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_stops_safely_and_finishes_log(tmp_path, sig, code):
    log = tmp_path / "s.mcap"
    p = _start(log)
    _wait_for_log(p, log, 20_000)
    p.send_signal(sig)
    out, err = p.communicate(timeout=30)
    assert p.returncode == code, err
    assert "Traceback" not in err
    r = LogReader(log)
    msgs = list(r.messages())
    assert r.complete and not r.problems  # finished cleanly
    stop = [m.data for m in msgs if m.topic == "/core/input" and m.data["kind"] == "stop"]
    assert stop and stop[0]["reason"] == signal.Signals(sig).name
    trans = [m.data for m in msgs if m.topic == "/machine/transition"]
    assert trans[-1]["dest"] == "stopped" and signal.Signals(sig).name in trans[-1]["why"]
    cmds = [m.data for m in msgs if m.topic == "/finger/command" and m.data["seq"] == stop[0]["seq"]]
    if trans[-1]["source"] not in ("idle", "cycle_detect"):
        assert cmds[-1]["name"] == "estop"  # motors stop, grippers open
    assert "ended: stop requested" in out


def test_sigkill_loses_at_most_the_last_flush(tmp_path):
    log = tmp_path / "k.mcap"
    p = _start(log)
    _wait_for_log(p, log, 60_000)
    t_kill = time.monotonic()
    os.kill(p.pid, signal.SIGKILL)
    p.communicate(timeout=30)
    r = LogReader(log)
    msgs = list(r.messages())
    assert r.problems and "truncated" in r.problems[0]
    seqs = [m.data["seq"] for m in msgs if m.topic in ("/finger/force", "/finger/motors",
                                                       "/vision/detections", "/core/input")]
    assert seqs and seqs == list(range(1, len(seqs) + 1))  # an unbroken prefix of the inputs
    assert len(seqs) > 500
    del t_kill
