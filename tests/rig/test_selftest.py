"""The self-test against the firmware emulator: passes on a healthy finger,
fails (exit 1) on an injected stuck sensor and on a stalled motor, and logs
everything to MCAP like a run."""
from __future__ import annotations

import io

from teapluck.drivers.emulator import Emulator
from teapluck.drivers.physics import FingerParams
from teapluck.replays.logs import LogReader
from teapluck.rig import cli
from teapluck.rig.selftest import SelftestLimits, selftest_port
from teapluck.runtime.config import Config

# a 1 s force window; motor deadlines with room for a loaded 2-core machine
LIM = SelftestLimits(move_timeout_s=2.0)


def _rows(res):
    return {c.name: c for c in res.checks}


def test_healthy_finger_passes_and_is_logged(tmp_path):
    log = tmp_path / "selftest.mcap"
    out = io.StringIO()
    with Emulator(seed=21) as emu:
        code = cli.main(["selftest", "--port", emu.port, "--seconds", "1", "--log", str(log)], stdout=out)
        trips = emu.firmware.watchdog_trips
    text = out.getvalue()
    assert code == 0, text
    assert "self-test PASSED" in text and trips == 1
    for name in ("handshake", "force noise", "force drift", "sample rate", "motor a_switch", "motor a_pull",
                 "motor b_switch", "watchdog", "e-stop"):
        assert f"{name} " in text
    reader = LogReader(log)
    msgs = list(reader.messages())
    assert reader.complete and not reader.problems
    assert reader.read_metadata()["mode"] == "selftest"
    inputs = [m.data for m in msgs if m.topic in ("/finger/force", "/finger/motors", "/core/input")]
    seqs = sorted(d["seq"] for d in inputs)
    assert seqs == list(range(1, len(seqs) + 1)) and len(seqs) > 1000
    names = [m.data["name"] for m in msgs if m.topic == "/finger/command"]
    assert "move_to" in names and "estop" in names and "home" in names
    assert any(m.data.get("kind") == "device_fault" and m.data["code"] == "watchdog" for m in msgs
               if m.topic == "/core/input")
    (summary,) = [m.data for m in msgs if m.topic == "/run/summary"]
    assert summary["selftest"]["ok"] is True and len(summary["selftest"]["checks"]) == 9


def test_stuck_sensor_fails():
    with Emulator(FingerParams(stuck_sensor_at_s=0.0), seed=22) as emu:
        res = selftest_port(emu.port, Config(), seconds=1.0, limits=LIM)
    rows = _rows(res)
    assert not res.ok
    assert not rows["force noise"].ok and "sensor stuck" in rows["force noise"].detail
    assert [c.name for c in res.checks if not c.ok] == ["force noise"]


def test_sensor_that_sticks_after_the_start_fails():
    """Alive for the first part of the window, then frozen at its last count:
    some values differ, but one of them is held far longer than noise allows."""
    with Emulator(FingerParams(stuck_sensor_at_s=0.5), seed=24) as emu:
        res = selftest_port(emu.port, Config(), seconds=2.0, limits=LIM)
    rows = _rows(res)
    assert not rows["force noise"].ok and "sensor stuck" in rows["force noise"].detail


def test_stalled_motor_fails_exit_1(tmp_path):
    out = io.StringIO()
    with Emulator(FingerParams(stalled_motor="a_pull"), seed=23) as emu:
        code = cli.main(["selftest", "--port", emu.port, "--seconds", "1", "--no-log", "--move-timeout", "2"],
                        stdout=out)
    text = out.getvalue()
    assert code == 1, text
    line = next(ln for ln in text.splitlines() if ln.startswith("motor a_pull"))
    assert "FAIL" in line and "stalled flag set" in line
    assert all("PASS" in ln for ln in text.splitlines() if ln.startswith(("motor a_switch", "motor b_switch",
                                                                          "watchdog", "e-stop")))
    assert "self-test FAILED (1 of 9 checks)" in text


def test_no_port_is_bad_input(capsys, tmp_path):
    assert cli.main(["selftest", "--port", "/dev/nonexistent-teapluck", "--no-log"]) == 2
    assert "no such port" in capsys.readouterr().err
    assert cli.main(["selftest", "--port", "x", "--seconds", "0"]) == 2
