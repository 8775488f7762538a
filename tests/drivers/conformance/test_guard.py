"""Conformance, version 2: the guarded close and the device's force limit
(``docs/protocol.md``, section 9), against every device of the fixture."""
from __future__ import annotations

import math

from teapluck.drivers import protocol as P
from teapluck.vocab.faults import DEVICE_FAULTS

SPM = 200
NEAR = int((6.0 - 2.2) * SPM)  # a 1.5 mm stem is touched at a 1.5 mm gap: start closing slowly above it


def v2(device, *argv: str):
    d = device(*argv)
    assert d.hello(2).protocol == 2
    return d


def at_near(d) -> None:
    """Both pairs fast to the slow-down gap, and wait until they are there."""
    mark = d.mark()
    for m in (0, 2):
        assert isinstance(d.command(P.MoveToMsg(m, NEAR, 4000.0)), P.Ack)
    got = d.wait_for(lambda p: isinstance(p.msg, P.Status) and p.msg.motors[0] == (NEAR, 0)
                     and p.msg.motors[2] == (NEAR, 0), 1.0, since=mark)
    assert got is not None


def guard_done(d, mark: int, within_s: float = 3.0) -> P.Packet:
    got = d.wait_for(lambda p: isinstance(p.msg, P.GuardDone), within_s, since=mark)
    assert got is not None, "no GUARD_DONE"
    return got


def test_guarded_close_stops_at_the_force_and_holds(device) -> None:
    d = v2(device, "--stem-diameter", "1.5", "--noise", "0")
    assert isinstance(d.command(P.SetForceLimitMsg(7.0)), P.Ack)
    at_near(d)
    mark = d.mark()
    assert d.command(P.GuardedCloseMsg(0b101, 400.0, 4.0)) == P.Ack(d.last_seq, P.GuardedCloseMsg.TYPE)
    done = guard_done(d, mark)
    g = done.msg
    assert P.GUARD_REASONS[g.reason] == "reached"
    assert 4.0 <= g.newtons < 4.1 and g.raw == round(512 + 200 * g.newtons)
    # the FORCE frame of the stopping sample came first, with the same sample at the same time
    forces = [p for p in d.received[mark:d.received.index(done)] if isinstance(p.msg, P.Force)]
    last = forces[-1]
    assert last.time_us + (len(last.msg.samples) - 1) * last.msg.period_us == done.time_us
    assert last.msg.samples[-1] == (g.raw, g.newtons)
    assert g.positions[0] > NEAR and g.positions[2] > NEAR and g.positions[1] == 0
    # holding: the motors stay where they stopped, the force stays at the stop
    mark = d.mark()
    d.settle(0.1)
    status = d.since(mark, P.Status)
    assert status and all(s.motors[0] == (g.positions[0], 0) and s.motors[2] == (g.positions[2], 0)
                          for s in status)
    assert all(abs(n - g.newtons) < 0.051 for f in d.since(mark, P.Force) for _, n in f.samples)
    assert not d.since(mark, (P.GuardDone, P.Fault))


def test_guarded_close_on_nothing_ends_at_the_limit(device) -> None:
    d = v2(device, "--no-stem", "--noise", "0")
    at_near(d)
    mark = d.mark()
    assert isinstance(d.command(P.GuardedCloseMsg(0b101, 2000.0, 4.0)), P.Ack)
    g = guard_done(d, mark).msg
    assert P.GUARD_REASONS[g.reason] == "limit" and g.newtons == 0.0
    assert g.positions[0] == g.positions[2] == 6 * SPM  # jaws touching


def test_guarded_close_of_one_pair(device) -> None:
    d = v2(device, "--no-stem", "--noise", "0")
    mark = d.mark()
    assert isinstance(d.command(P.GuardedCloseMsg(0b100, 2000.0, 4.0)), P.Ack)
    g = guard_done(d, mark).msg
    assert P.GUARD_REASONS[g.reason] == "limit" and g.positions == (0, 0, 6 * SPM)


def test_a_command_on_a_guarded_motor_cancels_first(device) -> None:
    d = v2(device, "--no-stem", "--noise", "0")
    assert isinstance(d.command(P.GuardedCloseMsg(0b101, 200.0, 4.0)), P.Ack)
    d.settle(0.02)
    mark = d.mark()
    d.send(P.MoveToMsg(1, 100, 1000.0))  # A-pull is not guarded: the move goes on
    assert d.wait_for(lambda p: isinstance(p.msg, P.Ack), 0.05, since=mark) is not None
    assert not d.since(mark, P.GuardDone)
    mark = d.mark()
    stop = d.send(P.StopMsg(0b001))
    got = d.wait_for(lambda p: isinstance(p.msg, P.Ack) and p.msg.acked_seq == stop, 0.05, since=mark)
    assert got is not None
    kinds = [type(m) for m in d.since(mark, (P.GuardDone, P.Ack))]
    assert kinds == [P.GuardDone, P.Ack]  # GUARD_DONE cancelled, then the command's ACK
    g = d.since(mark, P.GuardDone)[0]
    assert P.GUARD_REASONS[g.reason] == "cancelled"
    d.settle(0.1)
    assert len(d.since(mark, P.GuardDone)) == 1  # exactly one per move


def test_a_new_session_ends_a_guarded_close_silently(device) -> None:
    d = v2(device, "--no-stem")
    assert isinstance(d.command(P.GuardedCloseMsg(0b101, 200.0, 4.0)), P.Ack)
    mark = d.mark()
    assert d.hello(2).protocol == 2
    d.settle(0.1)
    assert not d.since(mark, P.GuardDone)


def test_guarded_close_naks(device) -> None:
    d = v2(device, "--no-stem")
    assert isinstance(d.command(P.SetForceLimitMsg(7.0)), P.Ack)
    cases = [(P.GuardedCloseMsg(0b010, 400.0, 4.0), "bad_motor"),
             (P.GuardedCloseMsg(0b111, 400.0, 4.0), "bad_motor"),
             (P.GuardedCloseMsg(0, 400.0, 4.0), "bad_motor"),
             (P.GuardedCloseMsg(0b101, 2500.0, 4.0), "speed_range"),
             (P.GuardedCloseMsg(0b101, 0.0, 4.0), "speed_range"),
             (P.GuardedCloseMsg(0b101, -400.0, 4.0), "speed_range"),
             (P.GuardedCloseMsg(0b101, 400.0, 7.0), "bad_value"),
             (P.GuardedCloseMsg(0b101, 400.0, 0.0), "bad_value"),
             (P.GuardedCloseMsg(0b101, 400.0, math.nan), "bad_value"),
             (P.SetForceLimitMsg(0.0), "bad_value"), (P.SetForceLimitMsg(-1.0), "bad_value"),
             (P.SetForceLimitMsg(math.inf), "bad_value")]
    for msg, err in cases:
        nak = d.command(msg)
        assert isinstance(nak, P.Nak) and P.ERRORS[nak.error] == err, msg


def test_v2_messages_in_a_v1_session(device) -> None:
    d = device("--no-stem")
    assert d.hello(1).protocol == 1
    for msg in (P.GuardedCloseMsg(0b101, 400.0, 4.0), P.SetForceLimitMsg(7.0), P.ClearFaultMsg()):
        assert d.command(msg) == P.Nak(d.last_seq, msg.TYPE, P.ERR["protocol_version"])


def test_force_limit_stops_opens_faults_and_latches(device) -> None:
    d = v2(device, "--stem-diameter", "1.5", "--noise", "0")
    assert isinstance(d.command(P.SetForceLimitMsg(2.0)), P.Ack)
    at_near(d)
    mark = d.mark()
    assert isinstance(d.command(P.GuardedCloseMsg(0b101, 400.0, 1.9)), P.Ack)
    assert isinstance(d.command(P.VelocityMsg(0b101, 400.0)), P.Ack)  # cancels the close: no stop at 1.9 N
    fault = d.wait_for(lambda p: isinstance(p.msg, P.Fault), 3.0, since=mark)
    assert fault is not None and DEVICE_FAULTS[fault.msg.code] == "overforce"
    assert "limit 2.00 N" in fault.msg.message
    crossing = [s for f in d.since(mark, P.Force) for s in f.samples if s[1] > 2.0]
    assert crossing and crossing[0][1] < 2.1  # it acted on the first sample above the limit
    opened = d.wait_for(lambda p: isinstance(p.msg, P.Status) and p.msg.motors[2] == (0, 0)
                        and p.msg.motors[0] == (0, 0), 1.0, since=mark)
    assert opened is not None, "grippers not opened"
    for msg in (P.MoveToMsg(0, 100, 100.0), P.VelocityMsg(1, 10.0), P.SyncPullMsg(10, 10.0),
                P.HomeMsg(100.0), P.GuardedCloseMsg(0b101, 400.0, 1.0)):
        nak = d.command(msg)
        assert isinstance(nak, P.Nak) and P.ERRORS[nak.error] == "fault_latched", msg
    for msg in (P.StopMsg(0b111), P.EStopMsg(), P.TareMsg(), P.SetRateMsg(1000, 100)):
        assert isinstance(d.command(msg), P.Ack), msg
    assert len(d.since(mark, P.Fault)) == 1  # latched: reported once
    assert d.command(P.ClearFaultMsg()) == P.Ack(d.last_seq, P.ClearFaultMsg.TYPE)
    assert isinstance(d.command(P.HomeMsg(4000.0)), P.Ack)


def test_clear_fault_refused_while_the_force_is_above_the_limit(device) -> None:
    d = v2(device, "--no-stem", "--noise", "0")
    assert isinstance(d.command(P.SetCalibrationMsg(200.0, 512.0 + 200 * 3.0)), P.Ack)  # reads -3 N
    assert isinstance(d.command(P.SetCalibrationMsg(200.0, 512.0 - 200 * 3.0)), P.Ack)  # reads +3 N
    mark = d.mark()
    assert isinstance(d.command(P.SetForceLimitMsg(2.5)), P.Ack)
    fault = d.wait_for(lambda p: isinstance(p.msg, P.Fault), 0.1, since=mark)
    assert fault is not None and DEVICE_FAULTS[fault.msg.code] == "overforce"
    nak = d.command(P.ClearFaultMsg())
    assert isinstance(nak, P.Nak) and P.ERRORS[nak.error] == "fault_latched"
    assert isinstance(d.command(P.SetCalibrationMsg(200.0, 512.0)), P.Ack)
    d.settle(0.01)
    assert isinstance(d.command(P.ClearFaultMsg()), P.Ack)
    assert isinstance(d.command(P.MoveToMsg(2, 10, 100.0)), P.Ack)


def test_the_default_limit_is_10_n(device) -> None:
    d = v2(device, "--no-stem", "--noise", "0")
    mark = d.mark()
    assert isinstance(d.command(P.SetCalibrationMsg(200.0, 512.0 - 200 * 9.9)), P.Ack)
    d.settle(0.05)
    assert not d.since(mark, P.Fault)
    assert isinstance(d.command(P.SetCalibrationMsg(200.0, 512.0 - 200 * 10.1)), P.Ack)
    fault = d.wait_for(lambda p: isinstance(p.msg, P.Fault), 0.1, since=mark)
    assert fault is not None and DEVICE_FAULTS[fault.msg.code] == "overforce"
