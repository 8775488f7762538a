"""Firmware in the loop: the real host (teapluck-run, teapluck-rig selftest) against the
host-built firmware on its pty, exactly as against the board on /dev/ttyACM0."""
from __future__ import annotations

import io
import json
import subprocess
import sys

from fwproc import FirmwareProcess
from teapluck.replays.logs import LogReader
from teapluck.rig import cli as rig_cli


def test_teapluck_run_completes_plucks(firmware_exe, tmp_path) -> None:
    log = tmp_path / "fw.mcap"
    # A host process starved for a quarter of a second on a loaded shared machine is not
    # what this test is about (test_hostile.py checks the device's 250 ms watchdog)
    with FirmwareProcess(firmware_exe, "--seed", "3", "--watchdog-ms", "3000") as fw:
        p = subprocess.run([sys.executable, "-m", "teapluck.runtime.cli", "--port", fw.port, "--plucks", "2",
                            "--seed", "1", "--log", str(log), "--quiet",
                            "--set", "timeouts.sensor_stale_ms=500"],
                           capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    reader = LogReader(log)
    msgs = list(reader.messages())
    assert reader.complete and reader.read_metadata()["firmware"]["firmware"] == "teapluck-fw"
    (summary,) = [m.data for m in msgs if m.topic == "/run/summary"]
    assert summary["attempts"] == 2, json.dumps(summary)[:500]
    assert "stopped: 2 stems" in fw.summary, fw.summary  # the world saw both plucks


def test_rig_selftest_passes(firmware_exe) -> None:
    out = io.StringIO()
    with FirmwareProcess(firmware_exe, "--seed", "21") as fw:
        code = rig_cli.main(["selftest", "--port", fw.port, "--seconds", "1", "--no-log",
                             "--move-timeout", "3"], stdout=out)
    text = out.getvalue()
    assert code == 0, text
    assert "self-test PASSED" in text and "teapluck-fw" in text
    assert "watchdog trips 1" in fw.summary  # the self-test's watchdog drill, and only it
