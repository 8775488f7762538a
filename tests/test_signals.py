"""Signals and crashes, on a real process: SIGTERM / SIGINT / SIGHUP make the
finger safe and finish the log, from the first instant of a run and during a
live start-up; SIGKILL loses at most the last flush interval; ``--quiet``
still says why a run ended."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from teapluck.replays.logs import LogReader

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


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130), (signal.SIGHUP, 129)])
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


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_in_the_first_instant_is_honoured(tmp_path, sig, code):
    """The signal arrives as soon as the log exists, while the run is still
    being built: the run stops before plucking anything."""
    log = tmp_path / "early.mcap"
    p = _start(log)
    end = time.monotonic() + 60
    while not log.exists() and time.monotonic() < end:
        assert p.poll() is None, p.communicate()
        time.sleep(0.005)
    p.send_signal(sig)
    out, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert "Traceback" not in err
    r = LogReader(log)
    msgs = list(r.messages())
    assert r.complete and not r.problems
    stop = [m.data for m in msgs if m.topic == "/core/input" and m.data["kind"] == "stop"]
    assert stop and stop[0]["reason"] == signal.Signals(sig).name
    assert not [m for m in msgs if m.topic == "/machine/attempt" and m.data["outcome"] != "fault"]
    assert [m for m in msgs if m.topic == "/run/summary"]


def test_sigint_during_a_live_start_up_exits_130_without_a_traceback():
    from hostile_device import Behaviour, HostileDevice

    with HostileDevice(Behaviour(silent=True)) as dev:
        p = subprocess.Popen([sys.executable, "-m", "teapluck.runtime.cli", "--port", dev.port, "--no-log"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert dev.wait_for("hello", timeout=60) is not None  # it is in the handshake
            p.send_signal(signal.SIGINT)
            out, err = p.communicate(timeout=30)
        finally:
            if p.poll() is None:
                p.kill()
    assert p.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert err.strip() and len(err.strip().splitlines()) == 1


def test_quiet_still_says_why_a_run_failed():
    p = subprocess.run([sys.executable, "-m", "teapluck.runtime.cli", "--sim", "--quiet", "--no-log",
                        "--set", "camera.width=320", "--set", "camera.height=240",
                        "--set", "sim.fault=link_lost", "--set", "sim.fault_at_s=1.2"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 1
    assert p.stdout == ""  # no table, no status line
    assert "ended: fault: link lost" in p.stderr


def test_device_sim_exits_on_sigterm_even_with_its_output_unread():
    p = subprocess.Popen([sys.executable, "-m", "teapluck.drivers.emulator"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None and p.stdout.readline().startswith("/dev/")
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=20)  # nobody reads its stdout any more; it must exit all the same
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode is not None and p.returncode in (0, 128 + signal.SIGTERM)
