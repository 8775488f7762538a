"""``teapluck-emu://``: the real serial driver against the emulator in this
process, through pyserial's URL handlers; the query is the device-sim's
options; a bad URL is a clear error."""
from __future__ import annotations

import pytest
import serial

from teapluck.drivers.emulator.url import Serial, emulator_from_url
from teapluck.drivers.finger import FingerConnectError
from teapluck.vocab.commands import MoveTo, Tare
from teapluck.drivers.physics import FingerParams
from teapluck.drivers.serial_finger import SerialFinger
from teapluck.vocab.clock import MonotonicClock
from teapluck.vocab.events import ForceSample, MotorStatus

SPM = FingerParams().steps_per_mm


def _finger(url: str) -> SerialFinger:
    return SerialFinger(url, MonotonicClock(), ack_timeout_s=0.5)  # a loaded CI host


def test_the_serial_driver_runs_against_the_emulator_url(sink):
    f = _finger("teapluck-emu://?seed=3")
    f.connect(sink)
    try:
        port = f._port
        assert isinstance(port, Serial) and port.emulator is not None
        emu = port.emulator
        assert f.protocol == 2 and f.info["firmware"] == "teapluck-emu"
        f.send(Tare())
        target = int(2.0 * SPM)
        f.send(MoveTo("a_pull", target, 4000))
        assert emu.wait_for(lambda fw: abs(fw.physics.motors[1].pos - target) < 1, 10.0)
        assert sink.wait_count(ForceSample, 50, 10.0)
        assert sink.wait_for(lambda s: any(m.motor("a_pull").position == target for m in s.of(MotorStatus)), 10.0)
    finally:
        f.close()
    assert emu.disconnected  # closing the port stopped its emulator (and closed its pty)


def test_the_query_takes_the_device_sims_options(sink):
    emu = emulator_from_url("teapluck-emu://?seed=4&protocol=1&corrupt=0.001&latency_ms=2"
                            "&stall_motor=a_pull&stall_at=1.5&no_stem=1")
    assert emu.firmware.max_protocol == 1 and emu.firmware._no_stem
    assert emu.faults.corrupt_rate == 0.001 and emu.faults.latency_ms == 2.0
    assert emu.params.stalled_motor == "a_pull" and emu.params.stall_at_s == 1.5
    f = _finger("teapluck-emu://?seed=4&protocol=1")
    f.connect(sink)
    try:
        assert f.protocol == 1
    finally:
        f.close()


@pytest.mark.parametrize("url, why", [
    ("teapluck-emu://?bogus=1", "unknown option 'bogus'"),
    ("teapluck-emu://?seed=x", "argument --seed: invalid int value: 'x'"),
    ("teapluck-emu://?protocol=7", "argument --protocol: invalid choice"),
    ("teapluck-emu://?no_stem=maybe", "no_stem is a switch"),
    ("teapluck-emu://host/path", "takes only a query"),
])
def test_a_bad_url_is_a_one_line_error_naming_it(url, why):
    with pytest.raises(ValueError, match=why):
        emulator_from_url(url)
    with pytest.raises(serial.SerialException, match=why):
        serial.serial_for_url(url)
    with pytest.raises(FingerConnectError) as e:
        _finger(url).connect(lambda ev: None)
    assert url in str(e.value) and why.split(":")[0] in str(e.value) and "\n" not in str(e.value)
