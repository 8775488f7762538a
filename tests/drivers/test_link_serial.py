"""SerialFinger against the emulated firmware over a real pseudo-terminal."""
from __future__ import annotations

import errno
import os
import threading

import pytest
import serial

from teapluck.drivers import protocol as P
from teapluck.drivers import serial_finger as sf
from teapluck.drivers.emulator import Emulator, LinkFaults
from teapluck.drivers.finger import FingerCommandError, FingerConnectError
from teapluck.drivers.physics import FingerParams, Stem
from teapluck.drivers.serial_finger import SerialFinger, list_ports
from teapluck.vocab.clock import MonotonicClock
from teapluck.vocab.commands import (
    EmergencyStop,
    Home,
    MoveTo,
    SetCalibration,
    Stop,
    SyncPull,
    Tare,
    Velocity,
)
from teapluck.vocab.events import DeviceFault, ForceSample, LinkLost, MotorStatus

SPM = FingerParams().steps_per_mm


def connect(emu: Emulator, sink, **kw) -> SerialFinger:
    f = SerialFinger(emu.port, MonotonicClock(), **kw)
    f.connect(sink)
    return f


def test_handshake_and_streams(sink) -> None:
    with Emulator(seed=1) as emu:
        with connect(emu, sink) as f:
            assert f.info["protocol"] == P.PROTOCOL_VERSION
            assert f.info["firmware_version"] == "2.0.0" and f.info["firmware"] == "teapluck-emu"
            assert sink.wait_count(ForceSample, 200) and sink.wait_count(MotorStatus, 5)
            forces = sink.of(ForceSample)
            us = [e.device_us for e in forces]
            assert all(b - a == 1000 for a, b in zip(us, us[1:]))  # 1 kHz, nothing lost
            ts = [e.t_ns for e in forces]
            assert ts == sorted(ts)
            assert abs(forces[-1].newtons) < 0.2
            c = f.counters()
            assert c["crc_errors"] == 0 and c["seq_gaps"] == 0 and c["frames"] > 200
            assert f.ping() < 0.5


def test_clamp_pull_open_cycle(sink) -> None:
    """Close both pairs on a stem to 4 N, pull it apart, open: the physics
    behind the link does what the commands say."""
    with Emulator(seed=2, stem=Stem(diameter_mm=1.5)) as emu:
        with connect(emu, sink) as f:
            f.send(Tare())
            near = int((6.0 - 2.0) * SPM)
            f.send(MoveTo("a_switch", near, 4000))
            f.send(MoveTo("b_switch", near, 4000))
            assert emu.wait_for(lambda fw: all(abs(fw.physics.motors[i].pos - near) < 1 for i in (0, 2)))
            n0 = len(sink.events)
            f.send(Velocity(("a_switch", "b_switch"), 0.5 * SPM))
            assert sink.wait_for(lambda s: any(isinstance(e, ForceSample) and e.newtons >= 4.0
                                               for e in s.events[n0:]), 10.0)
            f.send(Stop(("a_switch", "b_switch")))
            assert emu.wait_for(lambda fw: not any(m.moving for m in fw.physics.motor_states()))
            with emu.cond:
                assert 3.9 < emu.physics.force_true < 5.0
                assert not emu.physics.state.crushed
            f.send(SyncPull(int(5 * SPM), 10 * SPM))
            assert emu.wait_for(lambda fw: fw.physics.state.separated, 5.0)
            f.send(Stop(("a_switch", "a_pull")))
            with emu.cond:
                a_pull = emu.physics.motors[1].pos
            f.send(MoveTo("a_switch", int(round(a_pull)), 4000))
            f.send(MoveTo("b_switch", 0, 4000))
            assert emu.wait_for(lambda fw: len(fw.history) == 1, 5.0)  # opened: next stem loaded
            assert emu.firmware.history[0]["outcome"] == "success"
            f.send(Home(4000))
            assert emu.wait_for(lambda fw: all(m.position == 0 and not m.moving
                                               for m in fw.physics.motor_states()), 5.0)
            assert sink.wait_for(lambda s: s.of(MotorStatus)[-1].motors[1].position == 0)
            assert f.counters()["naks"] == 0


def test_speed_limit_refused_like_sim(sink) -> None:
    with Emulator(seed=1) as emu, connect(emu, sink) as f:
        with pytest.raises(FingerCommandError, match="exceeds"):
            f.send(Velocity(("a_pull",), 1e6))
        with pytest.raises(FingerCommandError, match="position_range"):
            f.send(MoveTo("a_pull", -10, 100))
        f.send(SetCalibration(100.0, 512.0))


def test_disconnect_gives_one_link_lost_and_device_goes_safe(sink) -> None:
    with Emulator(seed=3, stem=Stem()) as emu:
        f = connect(emu, sink)
        f.send(Velocity(("a_switch", "b_switch"), 600))
        assert sink.wait_count(ForceSample, 50)
        emu.disconnect()
        assert sink.wait_count(LinkLost, 1)
        with pytest.raises(FingerCommandError, match="link lost"):
            f.send(Stop())
        f.close()
        f.close()
        assert len(sink.of(LinkLost)) == 1
        assert emu.wait_for(lambda fw: fw.watchdog_trips == 1, 3.0)
        assert emu.wait_for(lambda fw: fw.physics.gaps_mm() == (6.0, 6.0), 3.0)
        assert not any(m.moving for m in emu.physics.motor_states())


def test_disconnect_at_time(sink) -> None:
    with Emulator(seed=3, faults=LinkFaults(disconnect_at_s=0.4)) as emu:
        f = connect(emu, sink)
        assert sink.wait_count(LinkLost, 1, 5.0)
        f.close()
        assert "read failed" in sink.of(LinkLost)[0].reason


def test_one_percent_corruption_still_works(sink) -> None:
    # 1 % of bytes damaged: about a quarter of command/ACK exchanges fail, so
    # with the default 6 tries one of 20 commands fails now and then (and a
    # loaded machine misses 50 ms ACK deadlines): more tries, longer waits
    with Emulator(seed=4, faults=LinkFaults(corrupt_rate=0.01)) as emu:
        with connect(emu, sink, ack_timeout_s=0.2, retries=12) as f:
            assert sink.wait_count(ForceSample, 500, 10.0)
            for i in range(20):
                f.send(MoveTo("b_switch", 10 * (i + 1), 4000))
            assert emu.wait_for(lambda fw: round(fw.physics.motors[2].pos) == 200, 5.0)
            c = f.counters()
            assert c["crc_errors"] > 0 and c["bytes_dropped"] > 0 and c["seq_gaps"] > 0
            assert c["frames"] > 400
        assert emu.counters["bytes_corrupted"] > 0


def test_dropped_frames_are_sequence_gaps(sink) -> None:
    with Emulator(seed=5, faults=LinkFaults(drop_rate=0.05)) as emu:
        with connect(emu, sink) as f:
            assert sink.wait_count(ForceSample, 300)
            c = f.counters()
            assert c["seq_gaps"] > 0 and c["frames_missed"] >= c["seq_gaps"] and c["crc_errors"] == 0


def test_latency_and_jitter(sink) -> None:
    with Emulator(seed=6, faults=LinkFaults(latency_ms=5.0, jitter_ms=0.5)) as emu:
        with connect(emu, sink, ack_timeout_s=0.1) as f:
            rtts = [f.ping() for _ in range(5)]
            assert min(rtts) > 0.006  # 2 x (5 ms - 3 sigma)
            f.send(Tare())


def test_watchdog_fires_when_heartbeats_stop(sink) -> None:
    with Emulator(seed=7, stem=Stem()) as emu:
        with connect(emu, sink) as f:
            f.send(Velocity(("a_switch", "b_switch"), 300))
            f.heartbeat_enabled = False
            assert sink.wait_count(DeviceFault, 1, 3.0)
            assert sink.of(DeviceFault)[0].code == "watchdog"
            assert emu.wait_for(lambda fw: fw.physics.gaps_mm() == (6.0, 6.0), 3.0)
            with pytest.raises(FingerCommandError, match="fault_latched"):
                f.send(MoveTo("a_switch", 100, 100))
            f.send(EmergencyStop())  # still allowed


def test_reader_keeps_the_watchdog_fed_when_the_heartbeat_thread_starves(sink, monkeypatch) -> None:
    """A heartbeat thread that never gets the interpreter lock (a loaded
    machine, vision threads in the same process) must not trip the device:
    the reader, woken by every force frame, sends the heartbeat instead."""
    monkeypatch.setattr(SerialFinger, "_heartbeat_loop", lambda self: None)
    with Emulator(seed=8) as emu:
        with connect(emu, sink) as f:
            t0 = emu.firmware.now_us
            assert emu.wait_for(lambda fw: fw.now_us > t0 + 1_000_000, 5.0)  # 4 watchdog periods
            assert emu.firmware.watchdog_trips == 0 and not sink.of(DeviceFault)
            assert f.counters()["heartbeats"] >= 10
            assert emu.counters["max_host_silence_us"] < 250_000


def test_close_estops(sink) -> None:
    with Emulator(seed=8, stem=Stem()) as emu:
        f = connect(emu, sink)
        f.send(Velocity(("b_switch",), 1000))
        assert emu.wait_for(lambda fw: fw.physics.motors[2].pos > 300)
        f.close()
        assert emu.wait_for(lambda fw: fw.physics.motors[2].pos == 0 and not fw.physics.motors[2].vel, 3.0)
        assert not sink.of(LinkLost)
        with pytest.raises(FingerCommandError):
            f.send(Stop())


def test_2khz_stream(sink) -> None:
    with Emulator(seed=9) as emu:
        with connect(emu, sink, force_rate_hz=2000) as f:
            assert sink.wait_count(ForceSample, 1200)
            us = [e.device_us for e in sink.of(ForceSample)][-1000:]  # after the rate change
            assert all(b - a == 500 for a, b in zip(us, us[1:]))
            assert f.counters()["seq_gaps"] == 0


# -- connect errors ---------------------------------------------------------------

def test_no_such_port() -> None:
    with pytest.raises(FingerConnectError, match="no such port /dev/ttyNOPE.*list-ports"):
        SerialFinger("/dev/ttyNOPE", MonotonicClock()).connect(lambda e: None)


def test_permission_denied(monkeypatch) -> None:
    def deny(*a, **k):
        raise serial.SerialException(errno.EACCES, "could not open port /dev/ttyACM0: [Errno 13] Permission denied")
    monkeypatch.setattr(sf.serial, "serial_for_url", deny)
    with pytest.raises(FingerConnectError, match=r"dialout.*usermod -aG dialout \$USER.*log out"):
        SerialFinger("/dev/ttyACM0", MonotonicClock()).connect(lambda e: None)


def test_silent_device() -> None:
    master, slave = os.openpty()
    try:
        with pytest.raises(FingerConnectError, match="no answer"):
            SerialFinger(os.ttyname(slave), MonotonicClock(), handshake_timeout_s=0.3).connect(lambda e: None)
    finally:
        os.close(master)
        os.close(slave)


def test_echoing_url_is_not_a_finger() -> None:
    with pytest.raises(FingerConnectError, match="no HELLO reply"):
        SerialFinger("loop://", MonotonicClock(), handshake_timeout_s=0.3).connect(lambda e: None)


def test_wrong_protocol_version() -> None:
    master, slave = os.openpty()
    done = threading.Event()

    def device() -> None:
        dec = P.Decoder()
        while not done.is_set():
            try:
                data = os.read(master, 256)
            except OSError:
                return
            for pkt in dec.feed(data):
                if isinstance(pkt.msg, P.Hello):
                    os.write(master, P.encode(P.HelloReply(3, 9, 0, 0, 2000, 6000, 12, "future"), 0, 0))
                    return

    t = threading.Thread(target=device, daemon=True)
    t.start()
    try:
        with pytest.raises(FingerConnectError, match="protocol version 3"):
            SerialFinger(os.ttyname(slave), MonotonicClock()).connect(lambda e: None)
    finally:
        done.set()
        os.close(slave)
        t.join(2)
        os.close(master)


def test_list_ports() -> None:
    ports = list_ports()
    assert isinstance(ports, list) and all(isinstance(d, str) for d, _ in ports)


def test_device_sim_cli(sink, tmp_path) -> None:
    import signal
    import subprocess
    import sys

    link = tmp_path / "finger"
    p = subprocess.Popen([sys.executable, "-m", "teapluck.drivers.emulator", "--seed", "3",
                          "--drift", "5", "--link", str(link)], stdout=subprocess.PIPE, text=True)
    try:
        port = p.stdout.readline().strip()
        assert port.startswith("/dev/") and os.path.realpath(link) == port
        with SerialFinger(str(link), MonotonicClock()) as f:
            f.connect(sink)
            assert sink.wait_count(ForceSample, 20)
    finally:
        p.send_signal(signal.SIGINT)
        try:
            out, _ = p.communicate(timeout=30)  # generous: CI machines are shared
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            raise
    assert p.returncode == 0 and "stopped" in out and not link.exists()
