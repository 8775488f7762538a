"""The emulated firmware alone, in device time: exact and fast (no pty)."""
from __future__ import annotations

import numpy as np

from teapluck.drivers import protocol as P
from teapluck.drivers.emulator import WATCHDOG_US, Firmware
from teapluck.drivers.physics import FingerParams, Stem
from teapluck.vocab.faults import DEVICE_FAULTS


def fw_session(**kw) -> Firmware:
    fw = Firmware(FingerParams(), np.random.default_rng(3), **kw)
    fw.receive(P.Packet(1, 0, P.Hello(P.PROTOCOL_VERSION)))
    return fw


def drain(fw: Firmware) -> list[P.Message]:
    out = [m for m, _ in fw.outbox]
    fw.outbox.clear()
    return out


def test_no_stream_before_hello() -> None:
    fw = Firmware(FingerParams(), np.random.default_rng(0))
    fw.advance(10_000)
    assert not fw.outbox
    fw.receive(P.Packet(1, 0, P.MoveToMsg(0, 100, 100.0)))
    (nak,) = drain(fw)
    assert isinstance(nak, P.Nak) and P.ERRORS[nak.error] == "no_session"


def test_hello_reply_and_streams_at_1khz() -> None:
    fw = fw_session()
    (reply,) = drain(fw)
    assert isinstance(reply, P.HelloReply) and reply.protocol == P.PROTOCOL_VERSION
    fw.advance(100_000)
    msgs = drain(fw)
    forces = [m for m in msgs if isinstance(m, P.Force)]
    assert len(forces) == 100 and all(len(f.samples) == 1 for f in forces)
    assert sum(isinstance(m, P.Status) for m in msgs) == 10


def test_2khz_batches_two_samples_per_frame() -> None:
    fw = fw_session()
    fw.receive(P.Packet(2, 0, P.SetRateMsg(2000, 100)))
    drain(fw)
    fw.advance(50_000)
    forces = [m for m in drain(fw) if isinstance(m, P.Force)]
    assert sum(len(f.samples) for f in forces) == 98  # ticks 1000, 1500 .. 49500 (+ one pending)
    assert all(len(f.samples) == 2 and f.period_us == 500 for f in forces)


def test_retransmitted_command_executes_once() -> None:
    fw = fw_session()
    drain(fw)
    pkt = P.Packet(7, 0, P.MoveToMsg(1, 400, 4000.0))
    fw.receive(pkt)
    fw.advance(20_000)
    pos = fw.physics.motors[1].pos
    fw.receive(P.Packet(8, 0, P.Heartbeat()))
    fw.receive(pkt)  # the ACK was lost: the host sends the same seq again
    acks = [m for m in drain(fw) if isinstance(m, P.Ack)]
    assert acks == [P.Ack(7, P.MoveToMsg.TYPE)] * 2
    assert fw.physics.motors[1].pos == pos


def test_naks() -> None:
    fw = fw_session()
    drain(fw)
    cases = [(P.MoveToMsg(5, 0, 1.0), "bad_motor"), (P.MoveToMsg(0, -5, 1.0), "position_range"),
             (P.VelocityMsg(1, 1e6), "speed_range"), (P.SetRateMsg(5000, 100), "rate_range"),
             (P.HomeMsg(float("nan")), "bad_value"), (P.SetCalibrationMsg(0.0, 1.0), "bad_value")]
    for i, (msg, err) in enumerate(cases):
        fw.receive(P.Packet(10 + i, 0, msg))
        (nak,) = drain(fw)
        assert isinstance(nak, P.Nak) and P.ERRORS[nak.error] == err, msg


def test_watchdog_stops_opens_reports_and_latches() -> None:
    fw = fw_session(stem=Stem())
    fw.receive(P.Packet(2, 0, P.VelocityMsg(0b101, 1000.0)))
    drain(fw)
    fw.advance(WATCHDOG_US - 10_000)
    assert fw.latched is None and fw.physics.motors[0].pos > 0
    fw.advance(WATCHDOG_US + 2_000)
    faults = [m for m in drain(fw) if isinstance(m, P.Fault)]
    assert [DEVICE_FAULTS[f.code] for f in faults] == ["watchdog"]
    assert fw.latched == "watchdog"
    fw.advance(WATCHDOG_US + 300_000)
    up, low = fw.physics.gaps_mm()
    assert up == low == FingerParams().gap_open_mm  # grippers open
    fw.receive(P.Packet(3, 0, P.MoveToMsg(0, 100, 100.0)))
    (nak,) = [m for m in drain(fw) if isinstance(m, P.Nak)]
    assert P.ERRORS[nak.error] == "fault_latched"
    fw.receive(P.Packet(4, 0, P.Hello(P.PROTOCOL_VERSION)))  # a new session clears it
    assert fw.latched is None


def test_fresh_stem_after_each_open() -> None:
    fw = fw_session()
    first = fw.physics.stem
    assert first is not None
    fw.receive(P.Packet(2, 0, P.MoveToMsg(2, 400, 4000.0)))
    fw.advance(200_000)
    fw.receive(P.Packet(3, 0, P.MoveToMsg(2, 0, 4000.0)))
    fw.advance(400_000)
    assert fw.physics.stem is not None and fw.physics.stem != first
    assert len(fw.history) == 1


def test_no_stem_option() -> None:
    assert fw_session(no_stem=True).physics.stem is None


def test_calibration_sets_device_newtons() -> None:
    fw = fw_session(no_stem=True)
    fw.receive(P.Packet(2, 0, P.SetCalibrationMsg(100.0, 412.0)))
    drain(fw)
    fw.advance(5_000)
    raw, n = [m for m in drain(fw) if isinstance(m, P.Force)][-1].samples[0]
    assert abs(n - (raw - 412.0) / 100.0) < 1e-4


def test_seeded_deterministic() -> None:
    def run() -> list:
        fw = fw_session()
        fw.receive(P.Packet(2, 0, P.VelocityMsg(0b101, 400.0)))
        fw.advance(500_000)
        return [(m, t) for m, t in fw.outbox]
    assert run() == run()
