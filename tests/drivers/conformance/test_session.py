"""Conformance, version 1 behaviour: the doc's examples sent to a device, the
session, the streams, retransmissions, NAKs, resynchronisation, the watchdog.

Every test runs against each device of the ``device`` fixture (conftest.py);
assertions are what ``docs/protocol.md`` promises, never a device's noise.
"""
from __future__ import annotations

import math

import pytest

from teapluck.drivers import protocol as P
from teapluck.drivers import protocol_examples as X
from teapluck.vocab.faults import DEVICE_FAULTS

HOST_TYPES = {c for c in P.MESSAGES.values() if c.TYPE < 0x80}
SPM = 200  # steps per mm of the physics defaults (FingerParams)


def session(device, *argv: str, version: int = 2):
    d = device(*argv)
    reply = d.hello(version)
    assert reply.protocol == version
    return d


def examples(version: int) -> list[tuple[str, P.Message, int, int]]:
    return list(X.EXAMPLES if version == 1 else X.EXAMPLES_V2)


def test_before_hello_nothing_is_streamed_and_commands_are_refused(device) -> None:
    d = device("--no-stem")
    d.settle(0.05)
    assert not d.since(0, (P.Force, P.Status))
    nak = d.command(P.MoveToMsg(0, 100, 100.0))
    assert isinstance(nak, P.Nak) and P.ERRORS[nak.error] == "no_session"


@pytest.mark.parametrize("version", [1, 2])
def test_doc_examples_host_to_device(device, version) -> None:
    """Each host->device example of docs/protocol.md, sent as its exact wire
    bytes, gets the answer the page gives it: HELLO_REPLY, PONG, no answer for
    HEARTBEAT, ACK (or, in a v1 session, NAK protocol_version for a v2 message)."""
    d = device("--no-stem", "--noise", "0")
    sent = 0
    for title, msg, seq, t_us in examples(1) + examples(2):
        if type(msg) not in HOST_TYPES or isinstance(msg, P.Hello):
            continue
        if sent == 0:
            assert d.hello(version).protocol == version
        sent += 1
        wire = P.encode(msg, seq, t_us)
        mark = d.mark()
        d.write(wire)
        if isinstance(msg, P.Heartbeat):
            d.settle(0.01)
            assert not d.since(mark, (P.Ack, P.Nak, P.Pong)), title
        elif isinstance(msg, P.Ping):
            got = d.wait_for(lambda p: isinstance(p.msg, P.Pong), 0.05, since=mark)
            assert got is not None and got.msg == P.Pong(msg.token), title
        else:
            got = d.wait_for(lambda p: isinstance(p.msg, (P.Ack, P.Nak)) and p.msg.acked_seq == seq,
                             0.05, since=mark)
            assert got is not None, f"no answer to {title}"
            if msg.VERSION > version:
                assert got.msg == P.Nak(seq, msg.TYPE, P.ERR["protocol_version"]), title
            else:
                assert got.msg == P.Ack(seq, msg.TYPE), (title, got.msg)
    assert sent >= 14


def test_doc_nak_example_is_a_v1_session_answer(device) -> None:
    """The v2 page's NAK example is exactly what a v1 session answers to the
    GUARDED_CLOSE example."""
    d = session(device, "--no-stem", version=1)
    (_, close, seq, t_us), = [e for e in X.EXAMPLES_V2 if isinstance(e[1], P.GuardedCloseMsg)]
    (_, nak, _, _), = [e for e in X.EXAMPLES_V2 if isinstance(e[1], P.Nak)]
    mark = d.mark()
    d.write(P.encode(close, seq, t_us))
    got = d.wait_for(lambda p: isinstance(p.msg, P.Nak), 0.05, since=mark)
    assert got is not None and got.msg == nak


def test_device_to_host_types_are_answered_unknown_type(device) -> None:
    d = session(device, "--no-stem")
    for _, msg, seq, t_us in examples(1) + examples(2):
        if type(msg) in HOST_TYPES:
            continue
        mark = d.mark()
        d.write(P.encode(msg, seq, t_us))
        got = d.wait_for(lambda p: isinstance(p.msg, P.Nak) and p.msg.acked_seq == seq, 0.05, since=mark)
        assert got is not None and got.msg == P.Nak(seq, msg.TYPE, P.ERR["unknown_type"]), msg


def samples(frames: list[P.Packet]) -> list[tuple[int, tuple[int, float]]]:
    """(device time, sample) of every FORCE sample in ``frames``."""
    return [(p.time_us + i * p.msg.period_us, s) for p in frames if isinstance(p.msg, P.Force)
            for i, s in enumerate(p.msg.samples)]


def test_hello_reply_and_streams_at_their_rates(device) -> None:
    """FORCE at 1 kHz and STATUS at 100 Hz by the device's own clock (no
    sample missing, none doubled), then 2 kHz in batches of two."""
    d = device("--no-stem", "--noise", "0")
    reply = d.hello(2)
    assert reply.protocol == 2 and reply.max_rate_hz >= 2000 and reply.max_speed > 0
    mark = d.mark()
    d.settle(0.2)
    frames = d.received[mark:]
    got = samples(frames)
    ts = [t for t, _ in got]
    assert len(ts) >= 50 and all(b - a == 1000 for a, b in zip(ts, ts[1:]))
    assert all(s == (512, 0.0) for _, s in got)  # nothing clamped, no noise
    st = [p.time_us for p in frames if isinstance(p.msg, P.Status)]
    assert len(st) >= 5 and all(b - a == 10_000 for a, b in zip(st, st[1:]))
    seqs = [p.seq for p in frames]
    assert all((b - a) & 0xFFFF == 1 for a, b in zip(seqs, seqs[1:]))  # nothing lost on the way
    assert d.command(P.SetRateMsg(2000, 50)) == P.Ack(d.last_seq, P.SetRateMsg.TYPE)
    d.settle(0.02)
    mark = d.mark()
    d.settle(0.1)
    forces = [p for p in d.received[mark:] if isinstance(p.msg, P.Force)]
    assert forces and all(p.msg.period_us == 500 and len(p.msg.samples) == 2 for p in forces)
    ts = [t for t, _ in samples(forces)]
    assert all(b - a == 500 for a, b in zip(ts, ts[1:]))


def test_naks(device) -> None:
    d = session(device, "--no-stem")
    cases = [(P.MoveToMsg(5, 0, 1.0), "bad_motor"), (P.MoveToMsg(0, -5, 1.0), "position_range"),
             (P.MoveToMsg(0, 31 * SPM + 1, 1.0), "position_range"),
             (P.VelocityMsg(1, 1e6), "speed_range"), (P.VelocityMsg(0b1000, 1.0), "bad_motor"),
             (P.SetRateMsg(5000, 100), "rate_range"), (P.SetRateMsg(1000, 0), "rate_range"),
             (P.HomeMsg(math.nan), "bad_value"), (P.SetCalibrationMsg(0.0, 1.0), "bad_value"),
             (P.StopMsg(0b1000), "bad_motor")]
    for msg, err in cases:
        nak = d.command(msg)
        assert isinstance(nak, P.Nak) and P.ERRORS[nak.error] == err, msg


def test_retransmission_is_answered_again_not_executed_again(device) -> None:
    d = session(device, "--no-stem")
    first = d.command(P.MoveToMsg(2, 400, 4000.0), seq=100)
    assert first == P.Ack(100, P.MoveToMsg.TYPE)
    assert d.command(P.MoveToMsg(2, 0, 4000.0), seq=101) == P.Ack(101, P.MoveToMsg.TYPE)
    d.seq = 101
    # the same frame of seq 101 again: answered, not executed twice (harmless here), and
    # an older seq is a new command (only the last seq is remembered)
    assert d.command(P.MoveToMsg(2, 0, 4000.0), seq=101) == P.Ack(101, P.MoveToMsg.TYPE)
    assert d.command(P.MoveToMsg(2, 800, 4000.0), seq=102) == P.Ack(102, P.MoveToMsg.TYPE)
    mark = d.mark()
    assert d.command(P.MoveToMsg(2, 0, 4000.0), seq=102) == P.Ack(102, P.MoveToMsg.TYPE)  # a repeat
    got = d.wait_for(lambda p: isinstance(p.msg, P.Status) and p.msg.motors[2] == (800, 0), 1.0, since=mark)
    assert got is not None, "the repeated MOVE_TO to 0 was executed"


def test_bad_crc_garbage_and_overlong_frames_are_dropped_then_resync(device) -> None:
    d = session(device, "--no-stem")
    good = bytearray(P.encode(P.Ping(41), 9, 0))
    bad = bytes(good[:3]) + bytes([good[3] ^ 0x10]) + bytes(good[4:])
    for junk in (bad, b"\x01\x02\x03\x04\x05\x00", bytes(range(1, 256)) * 3 + b"\x00",
                 b"\x00\x00\x00", bytes([0x02, 0x04]) + b"\x00"):
        mark = d.mark()
        d.write(junk)
        d.settle(0.01)
        assert not d.since(mark, (P.Pong, P.Ack, P.Nak)), junk[:8]
    mark = d.mark()
    d.write(b"\x00" + bytes(good))
    assert d.wait_for(lambda p: p.msg == P.Pong(41), 0.05, since=mark) is not None
    # a frame cut short merges with the next and both are lost; the one after is answered
    mark = d.mark()
    d.write(bytes(good[:5]) + P.encode(P.Ping(42), 10, 0) + P.encode(P.Ping(43), 11, 0))
    got = d.wait_for(lambda p: isinstance(p.msg, P.Pong), 0.05, since=mark)
    assert got is not None and got.msg == P.Pong(43)


def test_watchdog_stops_opens_reports_and_latches(device) -> None:
    d = session(device, "--stem-diameter", "1.5", "--noise", "0")
    assert d.command(P.VelocityMsg(0b101, 1000.0)) == P.Ack(d.last_seq, P.VelocityMsg.TYPE)
    d.settle(0.05)
    d.heartbeat = False
    mark = d.mark()
    fault = d.wait_for(lambda p: isinstance(p.msg, P.Fault), 0.4, since=mark)
    assert fault is not None and DEVICE_FAULTS[fault.msg.code] == "watchdog"
    if not d.realtime:  # device time: within the documented 250 ms (+ one ADC tick)
        quiet_from = max(p.time_us for p in d.received[:mark]) if mark else 0
        assert fault.time_us - quiet_from <= 251_000 + 25_000
    d.heartbeat = True
    opened = d.wait_for(lambda p: isinstance(p.msg, P.Status) and p.msg.motors[2] == (0, 0)
                        and p.msg.motors[0][0] == p.msg.motors[1][0] and not p.msg.motors[0][1] & P.MOVING,
                        0.5, since=mark)
    assert opened is not None, "grippers not opened after the watchdog"
    nak = d.command(P.MoveToMsg(0, 100, 100.0))
    assert isinstance(nak, P.Nak) and P.ERRORS[nak.error] == "fault_latched"
    assert isinstance(d.command(P.StopMsg(0b111)), P.Ack)
    assert isinstance(d.command(P.ClearFaultMsg()), P.Nak)  # only HELLO clears a watchdog fault
    assert d.hello(2).protocol == 2
    assert d.command(P.MoveToMsg(0, 100, 100.0)) == P.Ack(d.last_seq, P.MoveToMsg.TYPE)


def test_hello_with_an_unknown_version_starts_no_session(device) -> None:
    d = device("--no-stem")
    for v in (0, 3, 200):
        assert d.hello(v).protocol == 2
    nak = d.command(P.TareMsg())
    assert isinstance(nak, P.Nak) and P.ERRORS[nak.error] == "no_session"


def test_a_version_1_device_negotiates_down(device) -> None:
    d = device("--no-stem", "--protocol", "1")
    assert d.hello(2).protocol == 1  # a v1 device answers with its own version ...
    nak = d.command(P.TareMsg())
    assert isinstance(nak, P.Nak) and P.ERRORS[nak.error] == "no_session"  # ... and starts no session
    assert d.hello(1).protocol == 1
    assert d.command(P.TareMsg()) == P.Ack(d.last_seq, P.TareMsg.TYPE)
    mark = d.mark()
    d.send(P.GuardedCloseMsg(0b101, 400.0, 4.0))  # a type it does not know: dropped
    d.settle(0.02)
    assert not d.since(mark, (P.Ack, P.Nak))
