"""The wire codec: round trips, resynchronisation after garbage, never raising."""
from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teapluck.drivers import protocol as P
from teapluck.drivers import protocol_examples as X

u8 = st.integers(0, 255)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
i32 = st.integers(-(2**31), 2**31 - 1)
f32 = st.floats(width=32, allow_nan=False)
text = st.text(max_size=40).filter(lambda s: len(s.encode()) <= 200)

MESSAGES = st.one_of(
    st.builds(P.Hello, u8),
    st.builds(P.SetRateMsg, u16, u16),
    st.builds(P.SetCalibrationMsg, f32, f32),
    st.just(P.Heartbeat()),
    st.builds(P.Ping, u32),
    st.builds(P.MoveToMsg, u8, i32, f32),
    st.builds(P.VelocityMsg, u8, f32),
    st.builds(P.SyncPullMsg, i32, f32),
    st.builds(P.StopMsg, u8),
    st.just(P.EStopMsg()),
    st.builds(P.HomeMsg, f32),
    st.just(P.TareMsg()),
    st.builds(P.HelloReply, u8, u8, u8, u8, u16, u32, u8, text),
    st.builds(P.Ack, u16, u8),
    st.builds(P.Nak, u16, u8, u8),
    st.builds(P.Force, u16, st.lists(st.tuples(u16, f32), min_size=1, max_size=P.MAX_BATCH).map(tuple)),
    st.builds(P.Status, st.tuples(*[st.tuples(i32, u8)] * 3)),
    st.builds(P.Fault, u8, u8, text),
    st.builds(P.Pong, u32),
    st.builds(P.GuardedCloseMsg, u8, f32, f32),
    st.builds(P.SetForceLimitMsg, f32),
    st.just(P.ClearFaultMsg()),
    st.builds(P.GuardDone, u8, u16, f32, st.tuples(i32, i32, i32)),
)
FRAMES = st.tuples(MESSAGES, u16, u32)


def test_crc_check_value() -> None:
    assert P.crc16(b"123456789") == 0x29B1


@given(st.binary(max_size=600))
def test_cobs_round_trip_and_no_zeros(data: bytes) -> None:
    enc = P.cobs_encode(data)
    assert 0 not in enc
    assert P.cobs_decode(enc) == data


@pytest.mark.parametrize("n", [0, 1, 253, 254, 255, 508, 509])
def test_cobs_block_boundaries(n: int) -> None:
    for data in (b"\x11" * n, b"\x11" * n + b"\x00", b"\x00" + b"\x11" * n):
        assert P.cobs_decode(P.cobs_encode(data)) == data


@given(FRAMES)
def test_message_round_trip(item) -> None:
    msg, seq, t = item
    wire = P.encode(msg, seq, t)
    assert wire.endswith(b"\x00") and 0 not in wire[:-1]
    d = P.Decoder()
    (pkt,) = d.feed(wire)
    assert (pkt.seq, pkt.time_us, pkt.msg) == (seq, t, msg)
    assert (d.frames, d.crc_errors, d.bytes_dropped) == (1, 0, 0)


@given(FRAMES, st.integers(1, 40))
def test_byte_at_a_time(item, chunk: int) -> None:
    msg, seq, t = item
    wire = P.encode(msg, seq, t) * 3
    d = P.Decoder()
    out = []
    for i in range(0, len(wire), chunk):
        out += d.feed(wire[i:i + chunk])
    assert [p.msg for p in out] == [msg] * 3


@settings(max_examples=300)
@given(st.lists(st.one_of(FRAMES.map(lambda f: ("frame", f)),
                          st.binary(max_size=80).map(lambda b: ("junk", b))), max_size=25),
       st.lists(st.integers(1, 64), min_size=1, max_size=8))
def test_garbage_interleaved(items, chunks) -> None:
    """Every valid frame that starts after a delimiter (or at the start) and is
    not cut comes out, in order; garbage never raises."""
    stream = bytearray()
    expected = []
    for kind, v in items:
        if kind == "frame":
            if not stream or stream[-1] == 0:
                expected.append(v)
            stream += P.encode(*v)
        else:
            stream += v
    d = P.Decoder()
    out = []
    i = k = 0
    while i < len(stream):
        n = chunks[k % len(chunks)]
        out += d.feed(bytes(stream[i:i + n]))
        i, k = i + n, k + 1
    got = [(p.msg, p.seq, p.time_us) for p in out]
    it = iter(got)
    for msg, seq, t in expected:  # a subsequence: junk may (very rarely) decode too
        assert any(g == (msg, seq, t) for g in it), f"lost {msg!r}"


@given(st.binary(max_size=2000), MESSAGES, u16, u32)
def test_random_bytes_never_raise_and_the_next_frame_decodes(data: bytes, msg, seq: int, t_us: int) -> None:
    """Any bytes are decoded without raising, every packet returned is
    counted as a frame, and after a frame delimiter the next good frame
    comes through exactly."""
    d = P.Decoder()
    junk = d.feed(data) + d.feed(b"\x00")
    assert d.frames == len(junk)
    (good,) = d.feed(P.encode(msg, seq, t_us))
    assert (good.msg, good.seq, good.time_us) == (msg, seq, t_us)
    assert d.frames == len(junk) + 1
    assert len(d._buf) <= P.MAX_FRAME + 2


@given(FRAMES, st.data())
def test_single_bit_flip_is_caught(item, data) -> None:
    msg, seq, t = item
    wire = bytearray(P.encode(msg, seq, t))
    i = data.draw(st.integers(0, len(wire) - 2))
    wire[i] ^= 1 << data.draw(st.integers(0, 7))
    d = P.Decoder()
    out = d.feed(bytes(wire) + b"\x00")  # a flip may create a 0x00 and split the frame
    assert all(p.msg != msg or p.seq != seq for p in out) or wire == P.encode(msg, seq, t)
    assert d.crc_errors + d.malformed >= 1


def test_good_crc_unknown_type_is_malformed() -> None:
    body = P.HEADER.pack(0x7F, 1, 2) + b"xy"
    wire = P.cobs_encode(body + struct.pack("<H", P.crc16(body))) + b"\x00"
    d = P.Decoder()
    assert d.feed(wire) == [] and d.malformed == 1


def test_encode_rejects_out_of_range() -> None:
    with pytest.raises(P.ProtocolError):
        P.encode(P.MoveToMsg(0, 2**40, 1.0), 0, 0)
    with pytest.raises(P.ProtocolError):
        P.encode(P.Force(1000, ()), 0, 0)


def test_every_message_type_has_an_example() -> None:
    assert {type(m) for _, m, _, _ in X.EXAMPLES + X.EXAMPLES_V2} == set(P.MESSAGES.values())
