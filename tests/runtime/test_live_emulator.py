"""The live path end to end: the real SerialFinger over a pseudo-terminal to
the firmware emulator, a camera thread, the positioner, the core thread and
the threaded recorder -- the code that drives the real rig."""
from __future__ import annotations

import pytest

from simhelpers import small_config
from teapluck.drivers.emulator import Emulator, LinkFaults
from teapluck.drivers.physics import FingerParams
from teapluck.replays.check import check_log
from teapluck.replays.logs import LogReader
from teapluck.runtime.live import run_live



def _live(tmp_path, emu: Emulator, plucks: int = 1, on_status=None, **cfg):
    # Real time on a shared 2-core machine: a 20 ms scheduling hiccup is not
    # what these tests are about (stale-sensor faults are tested in virtual time).
    c = small_config(run={"plucks": plucks}, timeouts={"sensor_stale_ms": 500.0}, **cfg)
    c.finger.port = emu.port
    log = tmp_path / "live.mcap"
    res, code = run_live(c, log, install_signals=False, on_status=on_status, status_period_s=0.02)
    return log, res, code


def test_full_pluck_over_pty(tmp_path):
    with Emulator(seed=3) as emu:
        log, res, code = _live(tmp_path, emu, plucks=2)
    assert (code, res.exit_reason) == (0, "completed 2 attempts")
    assert [a.outcome for a in res.attempts] == ["success", "success"]
    assert all(4.0 <= a.clamped_at_n < 4.3 for a in res.attempts)
    assert res.counters["frames"] > 1000 and res.counters["seq_gaps"] == 0
    r = check_log(log)
    assert r.ok, r.divergence and r.divergence.describe()
    meta = LogReader(log).read_metadata()
    assert meta["mode"] == "live" and meta["firmware"]


def test_disconnect_during_clamp_is_safe(tmp_path):
    def pull_cable(core, machine, camera=None):
        if machine.state == "cycle_clamp":
            emu.disconnect()

    with Emulator(seed=4) as emu:
        log, res, code = _live(tmp_path, emu, on_status=pull_cable)
        assert emu.wait_for(lambda fw: not any(m.vel for m in fw.physics.motors), timeout=5.0)
        up, low = emu.physics.gaps_mm()
    # the link loss reaches the host as link_lost, or -- if the pty's hang-up
    # is noticed late on a loaded machine -- first as a stale sensor: both halt safe
    assert code == 1 and ("link lost" in res.exit_reason or "sensor stale" in res.exit_reason)
    # the device's watchdog stopped the motors and opened the grippers
    assert up > 2.5 and low > 2.5
    reader = LogReader(log)
    msgs = list(reader.messages())
    assert reader.complete and not reader.problems  # the log was finished cleanly
    trans = [m.data for m in msgs if m.topic == "/machine/transition"]
    assert trans[-1]["dest"] in ("fault_link_lost", "fault_sensor_stale")
    assert check_log(log).ok


def test_one_percent_corruption_still_completes(tmp_path):
    # a quarter of command exchanges fail at 1 % byte damage: more tries than the default
    with Emulator(seed=5, faults=LinkFaults(corrupt_rate=0.01)) as emu:
        log, res, code = _live(tmp_path, emu, finger={"ack_timeout_ms": 200.0, "retries": 12})
    assert (code, res.exit_reason) == (0, "completed 1 attempts")
    assert res.counters["crc_errors"] > 0  # and the counters say so
    assert check_log(log).ok


@pytest.mark.parametrize("at_s", [0.0, 2.0])
def test_stuck_sensor_over_emulator_ends_in_its_fault(tmp_path, at_s):
    """teapluck-device-sim --stuck-sensor-at S: the raw reading freezes at its
    last count; the run halts in fault_sensor_stuck (not 'completed' after
    three 'jaws closed on nothing')."""
    with Emulator(seed=6, params=FingerParams(stuck_sensor_at_s=at_s)) as emu:
        log, res, code = _live(tmp_path, emu, plucks=5, finger={"ack_timeout_ms": 200.0})
    assert code == 1 and res.faulted and "force sensor stuck" in res.exit_reason, res.exit_reason
    trans = [m.data for m in LogReader(log).messages() if m.topic == "/machine/transition"]
    assert trans[-1]["dest"] == "fault_sensor_stuck"
    assert check_log(log).ok
