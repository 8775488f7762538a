"""SerialFinger and protocol 2 over a real pseudo-terminal: the handshake
settles the version, the session set-up sets the device's force limit, the
guarded close's end and the device's overforce become events."""
from __future__ import annotations

import pytest

from teapluck.drivers.emulator import Emulator
from teapluck.drivers.finger import FingerCommandError
from teapluck.drivers.physics import FingerParams, Stem
from teapluck.drivers.serial_finger import SerialFinger
from teapluck.vocab.clock import MonotonicClock
from teapluck.vocab.commands import ClearFault, GuardedClose, MoveTo, SetCalibration, Tare
from teapluck.vocab.events import DeviceFault, GuardDone

SPM = FingerParams().steps_per_mm


def connect(emu: Emulator, sink, **kw) -> SerialFinger:
    f = SerialFinger(emu.port, MonotonicClock(), ack_timeout_s=0.5, **kw)  # a loaded CI host
    f.connect(sink)
    return f


def test_v2_session_sets_the_force_limit_and_reports_the_guarded_stop(sink) -> None:
    with Emulator(seed=2, stem=Stem(diameter_mm=1.5)) as emu:
        with connect(emu, sink, force_limit_n=7.0) as f:
            assert f.protocol == 2 and f.info["protocol"] == 2 and f.info["force_limit_n"] == 7.0
            with emu.cond:
                assert emu.firmware.guard.limit_n == 7.0
            f.send(Tare())
            near = int((6.0 - 2.2) * SPM)
            f.send(MoveTo("a_switch", near, 4000))
            f.send(MoveTo("b_switch", near, 4000))
            assert emu.wait_for(lambda fw: all(abs(fw.physics.motors[i].pos - near) < 1 for i in (0, 2)))
            f.send(GuardedClose(("a_switch", "b_switch"), 0.5 * SPM, 4.0))
            assert sink.wait_count(GuardDone, 1, 10.0)
            (g,) = sink.of(GuardDone)
            assert g.reason == "reached" and 4.0 <= g.newtons < 4.1
            with emu.cond:
                assert not any(emu.physics.motors[i].vel for i in (0, 2))  # stopped on the device
                assert 3.9 < emu.physics.force_true < 4.1


def test_rehandshake_keeps_the_version_and_sets_the_limit_again(sink) -> None:
    with Emulator(seed=2, no_stem=True) as emu:
        with connect(emu, sink, force_limit_n=6.5) as f:
            f.send(SetCalibration(200.0, 512.0 - 200 * 6.6))  # reads 6.6 N: over the limit
            assert sink.wait_count(DeviceFault, 1)
            assert sink.of(DeviceFault)[0].code == "overforce"
            with pytest.raises(FingerCommandError, match="fault_latched"):
                f.send(MoveTo("b_switch", 10, 100))
            with pytest.raises(FingerCommandError, match="fault_latched"):
                f.send(ClearFault())  # still reading 6.6 N
            f.send(SetCalibration(200.0, 512.0))
            f.rehandshake()
            assert f.protocol == 2
            with emu.cond:
                assert emu.firmware.guard.limit_n == 6.5 and emu.firmware.latched is None
            f.send(MoveTo("b_switch", 10, 100))


def test_a_v1_device_gets_a_v1_session(sink) -> None:
    with Emulator(seed=1, protocol=1) as emu:
        with connect(emu, sink, force_limit_n=7.0) as f:
            assert f.protocol == 1 and f.info["firmware_version"] == "1.0.0"
            assert "force_limit_n" not in f.info
            with pytest.raises(FingerCommandError, match="needs protocol version 2"):
                f.send(GuardedClose(("a_switch",), 400.0, 4.0))
            f.send(Tare())
            f.rehandshake()
            assert f.protocol == 1
        assert emu.firmware.rx_malformed == 0  # the host never sent it a v2 frame


def test_a_v1_host_on_a_v2_device(sink) -> None:
    with Emulator(seed=1) as emu:
        with connect(emu, sink, max_protocol=1, force_limit_n=7.0) as f:
            assert f.protocol == 1
            with emu.cond:
                assert emu.firmware.version == 1 and emu.firmware.guard.limit_n is None
            f.send(Tare())


def test_a_command_before_connecting_says_not_connected() -> None:
    with pytest.raises(FingerCommandError, match="not connected"):
        SerialFinger("loop://", MonotonicClock()).send(Tare())
