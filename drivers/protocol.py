"""The finger's wire protocol, versions 1 and 2: framing, messages and the codec.

Shared by the host driver (:mod:`.serial_finger`) and the firmware emulator
(:mod:`.emulator`), so the two cannot drift apart; ``docs/protocol.md`` is the
firmware author's copy and a test checks that its hex examples
(:mod:`.protocol_examples`) are what this codec produces. One file for the
framing, every message's byte layout and the codec, so that a message's
layout sits beside the code that packs and unpacks it.

Framing: every message is one *frame*::

    COBS( type u8 | seq u16 | time_us u32 | payload | crc16 u16 ) 0x00

little-endian, CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, as
``binascii.crc_hqx(data, 0xFFFF)``) over everything before it. COBS removes
every zero byte from the frame body, so 0x00 only ever ends a frame: a reader
that lost its place (garbage, a cut cable, a reset) resynchronises at the next
0x00. The decoder never raises on bad input; it counts what it threw away.

Version 2 adds the guarded close (the device stops closing at a force and
reports it) and a device-side force limit; the handshake settles on the
lower of the two sides' versions (``docs/protocol.md``, section 3).
"""
from __future__ import annotations

import binascii
import dataclasses
import math
import struct
from dataclasses import dataclass, field
from typing import ClassVar

from teapluck.vocab.errors import LinkError
from teapluck.vocab.faults import DEVICE_FAULTS

PROTOCOL_VERSION = 2  # the highest version this codec speaks
PROTOCOL_VERSIONS = (1, 2)
GUARD_MAX_SPEED = 2000.0  # steps/s: the fastest guarded close (the motors stop dead from it)
DEFAULT_FORCE_LIMIT_N = 10.0  # the device's force limit in a v2 session until SET_FORCE_LIMIT
MAX_FRAME = 254  # decoded bytes (header + payload + crc): one COBS block, no overhead beyond 1 byte
HEADER = struct.Struct("<BHI")
CRC = struct.Struct("<H")
MAX_BATCH = 8  # force samples per FORCE frame


class ProtocolError(LinkError, ValueError):
    """A message could not be encoded (a value out of the wire's range)."""


# -- framing ------------------------------------------------------------------

def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE; check value of b"123456789" is 0x29B1."""
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the output holds no 0x00.

    Each block is a code byte n followed by n-1 non-zero bytes; a code below
    0xFF means a zero followed the block in the input (except at the end)."""
    out = bytearray()
    for part in data.split(b"\x00"):
        while len(part) >= 254:
            out.append(0xFF)
            out += part[:254]
            part = part[254:]
        out.append(len(part) + 1)
        out += part
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Inverse of :func:`cobs_encode`; None if ``data`` is not valid COBS."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0 or i + code > n:
            return None
        block = data[i + 1:i + code]
        if 0 in block:
            return None
        out += block
        i += code
        if code < 0xFF and i < n:
            out.append(0)
    return bytes(out)


# -- messages -----------------------------------------------------------------

@dataclass(frozen=True)
class Message:
    """Base of every message: ``TYPE`` is its type byte, ``FMT`` (if fixed) the
    struct layout of its fields in declaration order."""

    TYPE: ClassVar[int] = 0
    FMT: ClassVar[str | None] = None
    ACKED: ClassVar[bool] = False  # host->device: device answers ACK or NAK
    VERSION: ClassVar[int] = 1  # the protocol version that introduced the message

    def pack(self) -> bytes:
        assert self.FMT is not None
        try:
            return struct.pack(self.FMT, *(getattr(self, f.name) for f in dataclasses.fields(self)))
        except struct.error as e:
            raise ProtocolError(f"{type(self).__name__}: {e}") from e

    @classmethod
    def unpack(cls, payload: bytes) -> "Message":
        assert cls.FMT is not None
        return cls(*struct.unpack(cls.FMT, payload))


# host -> device ----------------------------------------------------------------
@dataclass(frozen=True)
class Hello(Message):
    """Start (or restart) a session: clears a latched fault, stops motors."""
    protocol: int = PROTOCOL_VERSION
    TYPE: ClassVar[int] = 0x01
    FMT: ClassVar[str] = "<B"


@dataclass(frozen=True)
class SetRateMsg(Message):
    force_hz: int = 1000
    status_hz: int = 100
    TYPE: ClassVar[int] = 0x02
    FMT: ClassVar[str] = "<HH"
    ACKED: ClassVar[bool] = True


@dataclass(frozen=True)
class SetCalibrationMsg(Message):
    counts_per_newton: float = 200.0
    zero_counts: float = 512.0
    TYPE: ClassVar[int] = 0x03
    FMT: ClassVar[str] = "<ff"
    ACKED: ClassVar[bool] = True


@dataclass(frozen=True)
class Heartbeat(Message):
    TYPE: ClassVar[int] = 0x04
    FMT: ClassVar[str] = "<"


@dataclass(frozen=True)
class Ping(Message):
    token: int = 0
    TYPE: ClassVar[int] = 0x05
    FMT: ClassVar[str] = "<I"


@dataclass(frozen=True)
class MoveToMsg(Message):
    motor: int = 0
    position: int = 0
    speed: float = 0.0
    TYPE: ClassVar[int] = 0x10
    FMT: ClassVar[str] = "<Bif"
    ACKED: ClassVar[bool] = True


@dataclass(frozen=True)
class VelocityMsg(Message):
    mask: int = 0  # bit i = motor i
    speed: float = 0.0
    TYPE: ClassVar[int] = 0x11
    FMT: ClassVar[str] = "<Bf"
    ACKED: ClassVar[bool] = True


@dataclass(frozen=True)
class SyncPullMsg(Message):
    steps: int = 0
    speed: float = 0.0
    TYPE: ClassVar[int] = 0x12
    FMT: ClassVar[str] = "<if"
    ACKED: ClassVar[bool] = True


@dataclass(frozen=True)
class StopMsg(Message):
    mask: int = 0b111
    TYPE: ClassVar[int] = 0x13
    FMT: ClassVar[str] = "<B"
    ACKED: ClassVar[bool] = True


@dataclass(frozen=True)
class EStopMsg(Message):
    TYPE: ClassVar[int] = 0x14
    FMT: ClassVar[str] = "<"
    ACKED: ClassVar[bool] = True


@dataclass(frozen=True)
class HomeMsg(Message):
    speed: float = 0.0
    TYPE: ClassVar[int] = 0x15
    FMT: ClassVar[str] = "<f"
    ACKED: ClassVar[bool] = True


@dataclass(frozen=True)
class TareMsg(Message):
    TYPE: ClassVar[int] = 0x16
    FMT: ClassVar[str] = "<"
    ACKED: ClassVar[bool] = True


@dataclass(frozen=True)
class GuardedCloseMsg(Message):
    """v2: close the masked switch motors at ``speed`` until the device's
    force reaches ``force_n``, then stop dead and hold; answered by ACK, and
    by one GUARD_DONE when the move ends."""
    mask: int = 0b101
    speed: float = 0.0
    force_n: float = 4.0
    TYPE: ClassVar[int] = 0x17
    FMT: ClassVar[str] = "<Bff"
    ACKED: ClassVar[bool] = True
    VERSION: ClassVar[int] = 2


@dataclass(frozen=True)
class SetForceLimitMsg(Message):
    """v2: the device's hard force limit (newtons): above it the device stops,
    opens and latches an ``overforce`` FAULT."""
    limit_n: float = DEFAULT_FORCE_LIMIT_N
    TYPE: ClassVar[int] = 0x18
    FMT: ClassVar[str] = "<f"
    ACKED: ClassVar[bool] = True
    VERSION: ClassVar[int] = 2


@dataclass(frozen=True)
class ClearFaultMsg(Message):
    """v2: clear a latched ``overforce`` fault (a watchdog fault needs HELLO)."""
    TYPE: ClassVar[int] = 0x19
    FMT: ClassVar[str] = "<"
    ACKED: ClassVar[bool] = True
    VERSION: ClassVar[int] = 2


# device -> host ----------------------------------------------------------------
@dataclass(frozen=True)
class HelloReply(Message):
    protocol: int = PROTOCOL_VERSION
    fw_major: int = 0
    fw_minor: int = 0
    fw_patch: int = 0
    max_rate_hz: int = 2000
    max_speed: int = 0  # steps/s
    adc_bits: int = 12
    name: str = ""
    TYPE: ClassVar[int] = 0x81
    _FIX: ClassVar[struct.Struct] = struct.Struct("<BBBBHIB")

    def pack(self) -> bytes:
        try:
            return self._FIX.pack(self.protocol, self.fw_major, self.fw_minor, self.fw_patch,
                                  self.max_rate_hz, self.max_speed, self.adc_bits) + self.name.encode()
        except struct.error as e:
            raise ProtocolError(f"HelloReply: {e}") from e

    @classmethod
    def unpack(cls, payload: bytes) -> "HelloReply":
        n = cls._FIX.size
        return cls(*cls._FIX.unpack(payload[:n]), payload[n:].decode("utf-8", "replace"))


@dataclass(frozen=True)
class Ack(Message):
    acked_seq: int = 0
    acked_type: int = 0
    TYPE: ClassVar[int] = 0x82
    FMT: ClassVar[str] = "<HB"


@dataclass(frozen=True)
class Nak(Message):
    acked_seq: int = 0
    acked_type: int = 0
    error: int = 0
    TYPE: ClassVar[int] = 0x83
    FMT: ClassVar[str] = "<HBB"


@dataclass(frozen=True)
class Force(Message):
    """``samples`` of (raw ADC counts, newtons); the first was taken at the
    frame's ``time_us``, sample i at ``time_us + i * period_us``."""
    period_us: int = 1000
    samples: tuple[tuple[int, float], ...] = ()
    TYPE: ClassVar[int] = 0x84
    _S: ClassVar[struct.Struct] = struct.Struct("<Hf")

    def pack(self) -> bytes:
        if not 1 <= len(self.samples) <= MAX_BATCH:
            raise ProtocolError(f"Force: 1..{MAX_BATCH} samples, got {len(self.samples)}")
        try:
            return struct.pack("<HB", self.period_us, len(self.samples)) + b"".join(
                self._S.pack(r, n) for r, n in self.samples)
        except struct.error as e:
            raise ProtocolError(f"Force: {e}") from e

    @classmethod
    def unpack(cls, payload: bytes) -> "Force":
        period, n = struct.unpack_from("<HB", payload)
        if n < 1 or len(payload) != 3 + n * cls._S.size:
            raise struct.error("bad sample count")
        return cls(period, tuple(cls._S.unpack_from(payload, 3 + i * cls._S.size) for i in range(n)))


MOVING, STALLED, LIMIT = 1, 2, 4


@dataclass(frozen=True)
class Status(Message):
    """Three steppers in MOTORS order: (position steps, flags bit0 moving,
    bit1 stalled, bit2 limit)."""
    motors: tuple[tuple[int, int], ...] = ((0, 0), (0, 0), (0, 0))
    TYPE: ClassVar[int] = 0x85
    _S: ClassVar[struct.Struct] = struct.Struct("<iBiBiB")

    def pack(self) -> bytes:
        try:
            return self._S.pack(*(v for m in self.motors for v in m))
        except struct.error as e:
            raise ProtocolError(f"Status: {e}") from e

    @classmethod
    def unpack(cls, payload: bytes) -> "Status":
        v = cls._S.unpack(payload)
        return cls(((v[0], v[1]), (v[2], v[3]), (v[4], v[5])))


@dataclass(frozen=True)
class Fault(Message):
    code: int = 0
    detail: int = 0
    message: str = ""
    TYPE: ClassVar[int] = 0x86

    def pack(self) -> bytes:
        try:
            return struct.pack("<BB", self.code, self.detail) + self.message.encode()[:200]
        except struct.error as e:
            raise ProtocolError(f"Fault: {e}") from e

    @classmethod
    def unpack(cls, payload: bytes) -> "Fault":
        code, detail = struct.unpack_from("<BB", payload)
        return cls(code, detail, payload[2:].decode("utf-8", "replace"))


@dataclass(frozen=True)
class Pong(Message):
    token: int = 0
    TYPE: ClassVar[int] = 0x87
    FMT: ClassVar[str] = "<I"


GUARD_REASONS = {1: "reached", 2: "limit", 3: "stalled", 4: "cancelled"}
GRD = {v: k for k, v in GUARD_REASONS.items()}


@dataclass(frozen=True)
class GuardDone(Message):
    """v2: a guarded close ended (``reason``: GUARD_REASONS); ``raw`` and
    ``newtons`` are the sample it ended on (taken at the frame's time_us),
    ``positions`` the three motors' positions where they stopped."""
    reason: int = 1
    raw: int = 0
    newtons: float = 0.0
    positions: tuple[int, int, int] = (0, 0, 0)
    TYPE: ClassVar[int] = 0x88
    VERSION: ClassVar[int] = 2
    _S: ClassVar[struct.Struct] = struct.Struct("<BHfiii")

    def pack(self) -> bytes:
        try:
            return self._S.pack(self.reason, self.raw, self.newtons, *self.positions)
        except struct.error as e:
            raise ProtocolError(f"GuardDone: {e}") from e

    @classmethod
    def unpack(cls, payload: bytes) -> "GuardDone":
        v = cls._S.unpack(payload)
        return cls(v[0], v[1], v[2], (v[3], v[4], v[5]))


MESSAGES: dict[int, type[Message]] = {c.TYPE: c for c in (
    Hello, SetRateMsg, SetCalibrationMsg, Heartbeat, Ping, MoveToMsg, VelocityMsg, SyncPullMsg,
    StopMsg, EStopMsg, HomeMsg, TareMsg, GuardedCloseMsg, SetForceLimitMsg, ClearFaultMsg,
    HelloReply, Ack, Nak, Force, Status, Fault, Pong, GuardDone)}

# NAK error codes
ERRORS = {1: "bad_length", 2: "unknown_type", 3: "bad_motor", 4: "speed_range",
          5: "position_range", 6: "rate_range", 7: "fault_latched", 8: "no_session",
          9: "bad_value", 10: "protocol_version"}
ERR = {v: k for k, v in ERRORS.items()}
# FAULT codes (the table is the vocabulary's: the host names device faults by it)
FLT = {v: k for k, v in DEVICE_FAULTS.items()}


# -- the codec ----------------------------------------------------------------

@dataclass(frozen=True)
class Packet:
    """One decoded frame."""
    seq: int
    time_us: int
    msg: Message


def encode(msg: Message, seq: int, time_us: int) -> bytes:
    """One complete frame on the wire, delimiter included."""
    body = HEADER.pack(msg.TYPE, seq & 0xFFFF, time_us & 0xFFFFFFFF) + msg.pack()
    if len(body) + CRC.size > MAX_FRAME:
        raise ProtocolError(f"{type(msg).__name__}: frame of {len(body) + 2} bytes > {MAX_FRAME}")
    return cobs_encode(body + CRC.pack(crc16(body))) + b"\x00"


@dataclass
class Decoder:
    """Stream decoder: ``feed`` bytes as they come, get whole packets back.

    Counters: ``frames`` good frames, ``crc_errors`` frames whose CRC failed,
    ``malformed`` frames with a good CRC but an unknown type or a bad payload
    length (another protocol version?), ``bytes_dropped`` bytes discarded
    (bad COBS, bad CRC, overlong junk). Never raises on input.
    """

    frames: int = 0
    crc_errors: int = 0
    malformed: int = 0
    bytes_dropped: int = 0
    _buf: bytearray = field(default_factory=bytearray)

    def feed(self, data: bytes) -> list[Packet]:
        out: list[Packet] = []
        buf = self._buf
        buf += data
        start = 0
        while True:
            end = buf.find(0, start)
            if end < 0:
                break
            chunk = bytes(buf[start:end])
            start = end + 1
            if chunk:
                p = self._parse(chunk)
                if p is not None:
                    out.append(p)
        del buf[:start]
        if len(buf) > MAX_FRAME + 2:  # no delimiter for too long: junk
            self.bytes_dropped += len(buf)
            buf.clear()
        return out

    def _parse(self, chunk: bytes) -> Packet | None:
        body = cobs_decode(chunk)
        if body is None or len(body) < HEADER.size + CRC.size or len(body) > MAX_FRAME:
            self.bytes_dropped += len(chunk) + 1
            self.crc_errors += 1
            return None
        if crc16(body[:-2]) != CRC.unpack_from(body, len(body) - 2)[0]:
            self.bytes_dropped += len(chunk) + 1
            self.crc_errors += 1
            return None
        typ, seq, t_us = HEADER.unpack_from(body)
        cls = MESSAGES.get(typ)
        try:
            if cls is None:
                raise struct.error("unknown type")
            msg = cls.unpack(body[HEADER.size:-2])
        except (struct.error, ValueError, TypeError):
            self.malformed += 1
            self.bytes_dropped += len(chunk) + 1
            return None
        self.frames += 1
        return Packet(seq, t_us, msg)


def f32(x: float) -> float:
    """What a float becomes on the wire (for comparisons in tests)."""
    return struct.unpack("<f", struct.pack("<f", x))[0] if math.isfinite(x) else x
