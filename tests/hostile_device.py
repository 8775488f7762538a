"""A hostile finger for tests: a fake device on a pseudo-terminal that speaks
the wire protocol (docs/protocol.md) from its own small codec -- not
``drivers/protocol.py``, so a bug in the shared codec cannot hide itself --
and misbehaves on purpose: silence, floods of junk, NaN force, a device that
never homes, a reset mid-run, wrong versions and limits in its HELLO_REPLY,
silence after a given command.

It is deliberately simple: motors jump to their targets (a VELOCITY moves
them a little per status frame), the force is a constant plus a few counts of
deterministic noise. Every frame it receives is kept with its arrival time
(``received``), so a test can see what the host sent, and when.
"""
from __future__ import annotations

import math
import os
import pty
import select
import struct
import threading
import time
import tty
from dataclasses import dataclass, field

# -- the codec (docs/protocol.md, sections 2 and 6) ------------------------------------

HEADER = struct.Struct("<BHI")
HELLO, SET_RATE, SET_CAL, HEARTBEAT, PING = 0x01, 0x02, 0x03, 0x04, 0x05
MOVE_TO, VELOCITY, SYNC_PULL, STOP, ESTOP, HOME, TARE = 0x10, 0x11, 0x12, 0x13, 0x14, 0x15, 0x16
HELLO_REPLY, ACK, NAK, FORCE, STATUS, FAULT, PONG = 0x81, 0x82, 0x83, 0x84, 0x85, 0x86, 0x87
NO_SESSION = 8
NAMES = {HELLO: "hello", SET_RATE: "set_rate", SET_CAL: "set_calibration", HEARTBEAT: "heartbeat",
         PING: "ping", MOVE_TO: "move_to", VELOCITY: "velocity", SYNC_PULL: "sync_pull", STOP: "stop",
         ESTOP: "estop", HOME: "home", TARE: "tare"}


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def cobs(data: bytes) -> bytes:
    out, run = bytearray(), bytearray()
    for b in data:
        if b == 0:
            out += bytes([len(run) + 1]) + run
            run.clear()
        else:
            run.append(b)
            if len(run) == 254:
                out += b"\xff" + run
                run.clear()
    out += bytes([len(run) + 1]) + run
    return bytes(out)


def uncobs(data: bytes) -> bytes | None:
    out, i = bytearray(), 0
    while i < len(data):
        code = data[i]
        if code == 0 or i + code > len(data) + 1:
            return None
        out += data[i + 1:i + code]
        i += code
        if code < 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


def frame(typ: int, seq: int, t_us: int, payload: bytes = b"") -> bytes:
    body = HEADER.pack(typ, seq & 0xFFFF, t_us & 0xFFFFFFFF) + payload
    return cobs(body + struct.pack("<H", crc16(body))) + b"\x00"


def parse(chunk: bytes) -> tuple[int, int, bytes] | None:
    body = uncobs(chunk)
    if body is None or len(body) < HEADER.size + 2:
        return None
    if crc16(body[:-2]) != struct.unpack_from("<H", body, len(body) - 2)[0]:
        return None
    typ, seq, _ = HEADER.unpack_from(body)
    return typ, seq, body[HEADER.size:-2]


# -- the device ----------------------------------------------------------------------

@dataclass
class Behaviour:
    """How the device misbehaves (everything off: a dull but correct finger)."""

    silent: bool = False  # never answers anything
    junk_flood: bool = False  # answers every HELLO with a burst of random bytes, never a reply
    protocol: int = 1
    max_speed: int = 6000
    adc_bits: int = 12
    short_hello: bool = False  # HELLO_REPLY cut after 4 payload bytes
    nan_after: int | None = None  # force samples, then NaN newtons ...
    nan_value: float = math.nan  # ... (or inf)
    never_home: bool = False  # HOME is acked, the motors never get there
    reset_after: int | None = None  # force samples, then the device reboots (clock and seq from 0)
    quiet_after: str | None = None  # the name of a command after which it falls silent
    junk_every: int = 0  # force frames between bursts of junk bytes (0: none)


@dataclass
class Received:
    t_ns: int  # time.monotonic_ns() at arrival
    typ: int
    seq: int
    payload: bytes

    @property
    def name(self) -> str:
        return NAMES.get(self.typ, hex(self.typ))


class HostileDevice:
    """``with HostileDevice(Behaviour(...)) as dev: ... dev.port ...``"""

    def __init__(self, behaviour: Behaviour | None = None, seed: int = 1) -> None:
        self.b = behaviour or Behaviour()
        self.received: list[Received] = []
        self.cond = threading.Condition()
        self._rng = seed
        self._master, slave = pty.openpty()
        tty.setraw(slave)
        self.port = os.ttyname(slave)
        self._slave = slave
        os.set_blocking(self._master, False)
        self._stop = threading.Event()
        self._t0 = time.monotonic_ns()
        self._seq = 0
        self._session = False
        self._quiet = False
        self._samples = 0
        self._rebooted = False
        self._pos = [0, 0, 0]
        self._vel = [0.0, 0.0, 0.0]
        self._last_ack: tuple[int, bytes] | None = None
        self._force_hz, self._status_hz = 1000, 100
        self._buf = bytearray()
        self._thread = threading.Thread(target=self._run, name="hostile-device", daemon=True)

    # -- lifecycle ---------------------------------------------------------------------
    def __enter__(self) -> "HostileDevice":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def wait_for(self, name: str, timeout: float = 10.0) -> Received | None:
        """The first received frame of that command name (waits on a condition)."""
        with self.cond:
            self.cond.wait_for(lambda: any(r.name == name for r in self.received), timeout)
            return next((r for r in self.received if r.name == name), None)

    # -- the loop ----------------------------------------------------------------------
    def _us(self) -> int:
        return (time.monotonic_ns() - self._t0) // 1000

    def _noise(self) -> int:
        self._rng = (self._rng * 1103515245 + 12345) & 0x7FFFFFFF
        return (self._rng >> 16) % 7 - 3

    def _send(self, typ: int, payload: bytes = b"") -> None:
        if self._quiet or self.b.silent:
            return
        self._write(frame(typ, self._seq, self._us(), payload))
        self._seq = (self._seq + 1) & 0xFFFF

    def _write(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except OSError:  # the host is not reading or has gone: bytes lost, as on a real link
            pass

    def _run(self) -> None:
        next_force = next_status = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            wait = max(0.0, min(next_force, next_status) - now) if self._session else 0.05
            try:
                r, _, _ = select.select([self._master], [], [], min(wait, 0.05))
            except (OSError, ValueError):
                return
            if r:
                try:
                    data = os.read(self._master, 4096)
                except OSError:
                    data = b""
                self._feed(data)
            now = time.monotonic()
            if not self._session:
                next_force = next_status = now
                continue
            if now >= next_force:
                next_force += 1.0 / self._force_hz
                self._force()
            if now >= next_status:
                next_status += 1.0 / self._status_hz
                self._status()

    def _feed(self, data: bytes) -> None:
        self._buf += data
        while True:
            end = self._buf.find(0)
            if end < 0:
                return
            chunk, self._buf = bytes(self._buf[:end]), self._buf[end + 1:]
            got = parse(chunk) if chunk else None
            if got is None:
                continue
            typ, seq, payload = got
            with self.cond:
                self.received.append(Received(time.monotonic_ns(), typ, seq, payload))
                self.cond.notify_all()
            self._command(typ, seq, payload)

    def _command(self, typ: int, seq: int, payload: bytes) -> None:
        b = self.b
        if b.silent:
            return
        if typ == HELLO:
            if b.junk_flood:
                self._write(bytes((self._noise() * 37 + i) & 0xFF or 1 for i in range(2000)))
                return
            reply = struct.pack("<BBBBHIB", b.protocol, 1, 0, 0, 2000, b.max_speed, b.adc_bits) + b"hostile"
            self._send(HELLO_REPLY, reply[:4] if b.short_hello else reply)
            self._session = b.protocol == 1 and not self._rebooted
            return
        if typ in (HEARTBEAT,):
            return
        if typ == PING:
            self._send(PONG, payload[:4])
            return
        if not self._session or self._rebooted:  # a rebooted device has forgotten the session
            self._send(NAK, struct.pack("<HBB", seq, typ, NO_SESSION))
            return
        if self._last_ack is not None and self._last_ack[0] == seq:  # a retransmission
            self._send(ACK, self._last_ack[1])
            return
        self._execute(typ, payload)
        ack = struct.pack("<HB", seq, typ)
        self._last_ack = (seq, ack)
        self._send(ACK, ack)
        if b.quiet_after is not None and NAMES.get(typ) == b.quiet_after:
            self._quiet = True

    def _execute(self, typ: int, payload: bytes) -> None:
        if typ == SET_RATE:
            self._force_hz, self._status_hz = struct.unpack("<HH", payload)
        elif typ == MOVE_TO:
            motor, pos, _ = struct.unpack("<Bif", payload)
            self._pos[motor], self._vel[motor] = pos, 0.0
        elif typ == VELOCITY:
            mask, speed = struct.unpack("<Bf", payload)
            for i in range(3):
                if mask & (1 << i):
                    self._vel[i] = speed
        elif typ == SYNC_PULL:
            steps, _ = struct.unpack("<if", payload)
            self._pos[1] += steps
            self._pos[0] += steps
        elif typ == STOP:
            (mask,) = struct.unpack("<B", payload)
            for i in range(3):
                if mask & (1 << i):
                    self._vel[i] = 0.0
        elif typ == ESTOP:
            self._vel = [0.0, 0.0, 0.0]
            if not self.b.never_home:  # a finger that cannot home cannot open either
                self._pos[0] = self._pos[1]
                self._pos[2] = 0
        elif typ == HOME and not self.b.never_home:
            self._pos, self._vel = [0, 0, 0], [0.0, 0.0, 0.0]

    def _force(self) -> None:
        b = self.b
        self._samples += 1
        if b.reset_after is not None and self._samples == b.reset_after and not self._rebooted:
            self._rebooted = True  # power glitch: clock and sequence start again; the firmware streams on
            self._t0, self._seq, self._last_ack = time.monotonic_ns(), 0, None
        raw = 512 + self._noise()
        newtons = (raw - 512) / 200.0
        if b.nan_after is not None and self._samples > b.nan_after:
            newtons = b.nan_value
        self._send(FORCE, struct.pack("<HB", 1_000_000 // self._force_hz, 1) + struct.pack("<Hf", raw, newtons))
        if b.junk_every and self._samples % b.junk_every == 0:
            self._write(bytes(((self._noise() + 5) * 41 + i) & 0xFF for i in range(64)))

    def _status(self) -> None:
        for i in range(3):
            self._pos[i] += int(round(self._vel[i] / self._status_hz))
        payload = b"".join(struct.pack("<iB", p, 1 if v else 0) for p, v in zip(self._pos, self._vel))
        self._send(STATUS, payload)


@dataclass
class WriteLog:
    """Every frame the host writes, with its time: wraps the pyserial port a
    SerialFinger opened (a fake link in front of the real one)."""

    frames: list[tuple[int, int]] = field(default_factory=list)  # (time.monotonic_ns(), type)

    def wrap_port(self, port: object) -> None:
        log = self
        real_write = port.write  # type: ignore[attr-defined]

        def write(data: bytes) -> int:
            for chunk in bytes(data).split(b"\x00"):
                got = parse(chunk) if chunk else None
                if got is not None:
                    log.frames.append((time.monotonic_ns(), got[0]))
            return real_write(data)

        port.write = write  # type: ignore[attr-defined]
