"""Conformance: the watchdog against garbage, the slowest force rates, a
VELOCITY into a hard limit and a STOP during SYNC_PULL (docs/protocol.md,
sections 4-6), where the emulator and the firmware once disagreed.
"""
from __future__ import annotations

import pytest

from teapluck.drivers import protocol as P
from teapluck.vocab.faults import DEVICE_FAULTS

from .test_session import SPM, session

CLOSED = 6 * SPM  # a switch motor's hard limit with nothing between the jaws (gap_open_mm x steps/mm)


def test_garbage_does_not_feed_the_watchdog(device) -> None:
    d = session(device, "--no-stem", "--noise", "0")
    d.settle(0.05)
    d.heartbeat = False
    good = P.encode(P.Heartbeat(), 77, 0)
    bad_crc = good[:3] + bytes([good[3] ^ 0x10]) + good[4:]
    mark = d.mark()
    for _ in range(40):  # up to 800 ms of junk, a burst every 20 ms: the fault must come meanwhile
        d.write(bytes(range(1, 200)) + b"\x00" + bad_crc + b"\x01\x02\x03\x00")
        d.settle(0.02)
        if d.since(mark, P.Fault):
            break
    faults = d.since(mark, P.Fault)
    assert faults, "a flood of garbage kept the watchdog fed"
    assert DEVICE_FAULTS[faults[0].code] == "watchdog"


@pytest.mark.parametrize("force_hz", [10, 15])
def test_force_rates_below_16_hz_cap_period_us_and_keep_running(device, force_hz) -> None:
    d = session(device, "--no-stem", "--noise", "0")
    assert d.command(P.SetRateMsg(force_hz, 50)) == P.Ack(d.last_seq, P.SetRateMsg.TYPE)
    mark = d.mark()
    d.settle(0.35)
    frames = [p for p in d.received[mark:] if isinstance(p.msg, P.Force)]
    assert len(frames) >= 2, f"{len(frames)} FORCE frames in 0.35 s at {force_hz} Hz"
    assert all(p.msg.period_us == 0xFFFF and len(p.msg.samples) == 1 for p in frames)
    if not d.realtime:
        gaps = {b.time_us - a.time_us for a, b in zip(frames, frames[1:])}
        assert gaps <= {round(1e6 / force_hz) - 1, round(1e6 / force_hz), round(1e6 / force_hz) + 1}
    mark = d.mark()  # the device still answers: nothing died on the valid SET_RATE
    d.send(P.Ping(99))
    assert d.wait_for(lambda p: p.msg == P.Pong(99), 0.05, since=mark) is not None
    assert d.command(P.SetRateMsg(1000, 100)) == P.Ack(d.last_seq, P.SetRateMsg.TYPE)


def test_velocity_into_a_hard_limit_stops_there(device) -> None:
    d = session(device, "--no-stem", "--noise", "0")
    assert d.command(P.VelocityMsg(0b100, 4000.0)) == P.Ack(d.last_seq, P.VelocityMsg.TYPE)
    mark = d.mark()
    at_limit = d.wait_for(lambda p: isinstance(p.msg, P.Status) and p.msg.motors[2][1] & P.LIMIT
                          and not p.msg.motors[2][1] & P.MOVING, 1.0, since=mark)
    assert at_limit is not None, "B-switch still 'moving' at its hard limit (or never got there)"
    assert at_limit.msg.motors[2][0] == CLOSED
    mark = d.mark()
    d.settle(0.1)
    later = d.since(mark, P.Status)
    assert later and all(s.motors[2] == (CLOSED, P.LIMIT) for s in later)


@pytest.mark.parametrize("mask", [0b010, 0b011])
def test_stop_of_a_pull_during_sync_pull_keeps_the_grip(device, mask) -> None:
    d = session(device, "--no-stem", "--noise", "0")
    assert d.command(P.MoveToMsg(0, 400, 4000.0)) == P.Ack(d.last_seq, P.MoveToMsg.TYPE)
    mark = d.mark()
    assert d.wait_for(lambda p: isinstance(p.msg, P.Status) and p.msg.motors[0] == (400, 0), 1.0,
                      since=mark) is not None
    assert d.command(P.SyncPullMsg(3000, 2000.0)) == P.Ack(d.last_seq, P.SyncPullMsg.TYPE)
    mark = d.mark()
    assert d.wait_for(lambda p: isinstance(p.msg, P.Status) and p.msg.motors[1][0] >= 400, 1.0,
                      since=mark) is not None  # A-pull at full speed
    assert d.command(P.StopMsg(mask)) == P.Ack(d.last_seq, P.StopMsg.TYPE)
    mark = d.mark()
    still = d.wait_for(lambda p: isinstance(p.msg, P.Status)
                       and not any(f & P.MOVING for _, f in p.msg.motors), 1.0, since=mark)
    assert still is not None, "the motors did not come to rest after STOP"
    sw, pull = still.msg.motors[0][0], still.msg.motors[1][0]
    assert pull < 3000, "STOP did not stop A-pull"
    assert abs((sw - pull) - 400) <= 1, f"the upper grip changed by {sw - pull - 400} steps"
