"""Devices under test for the conformance suite: frames in, frames out.

Every device is driven the same way (``docs/protocol.md``; section 11 for
programs): :meth:`Device.send` writes one host frame (through the real codec),
:meth:`Device.wait_for` lets device time pass until a device frame matches,
:meth:`Device.settle` lets time pass. The host's heartbeat runs during both
unless :attr:`Device.heartbeat` is off (the watchdog tests).

* :class:`InProcessDevice` -- the emulated firmware in this process, stepped
  in device time: exact and fast, no threads.
* :class:`ProgramDevice` -- any device program on a pseudo-terminal (the
  emulator's ``teapluck-device-sim``, the C firmware's host build), in real
  time: waits are bounded by generous wall-clock limits, so a loaded machine
  makes them slower, never wrong.
"""
from __future__ import annotations

import os
import select
import shlex
import signal
import subprocess
import sys
import threading
import time
import tty
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Callable

from teapluck.drivers import protocol as P
from teapluck.drivers.emulator.cli import _parser, emulator_from_args

ROOT = Path(__file__).resolve().parents[3]
FIRMWARE_EXE = ROOT / "firmware" / "build" / "host" / "teapluck-fw"
ENV = "TEAPLUCK_DEVICE_EXE"
HEARTBEAT_US = 25_000
Pred = Callable[[P.Packet], bool]


class Device(ABC):
    """One device under test; ``argv`` are the section-11 options."""

    #: real time (a program on a pty) or device time (in-process)
    realtime = False

    def __init__(self) -> None:
        self.heartbeat = True
        self.seq = 0
        self.last_seq = 0  # the seq of the last command() (the heartbeat numbers frames too)
        self.received: list[P.Packet] = []

    # -- host side -----------------------------------------------------------
    def send(self, msg: P.Message, seq: int | None = None) -> int:
        """Write one host frame; returns its seq (the next one unless given)."""
        if seq is None:
            self.seq = (self.seq + 1) & 0xFFFF
            seq = self.seq
        self.write(P.encode(msg, seq, 0))
        return seq

    def command(self, msg: P.Message, seq: int | None = None, within_s: float = 0.05) -> P.Message:
        """Send an acked message and wait for the ACK/NAK that names it."""
        mark = self.mark()
        seq = self.last_seq = self.send(msg, seq)
        got = self.wait_for(lambda p: isinstance(p.msg, (P.Ack, P.Nak)) and p.msg.acked_seq == seq,
                            within_s, since=mark)
        assert got is not None, f"no ACK/NAK for {msg!r} (seq {seq})"
        return got.msg

    def hello(self, version: int, within_s: float = 0.05) -> P.HelloReply:
        mark = self.mark()
        self.send(P.Hello(version))
        got = self.wait_for(lambda p: isinstance(p.msg, P.HelloReply), within_s, since=mark)
        assert got is not None, f"no HELLO_REPLY to HELLO({version})"
        return got.msg  # type: ignore[return-value]

    def mark(self) -> int:
        """An index into :attr:`received`: wait for frames after this point."""
        return len(self.received)

    def since(self, mark: int, cls: type | tuple[type, ...] = P.Message) -> list[P.Message]:
        return [p.msg for p in self.received[mark:] if isinstance(p.msg, cls)]

    # -- the device ----------------------------------------------------------
    @abstractmethod
    def write(self, data: bytes) -> None:
        """Raw bytes to the device."""

    @abstractmethod
    def wait_for(self, pred: Pred, within_s: float, since: int | None = None) -> P.Packet | None:
        """The first frame after ``since`` (default: now) that matches, letting
        up to ``within_s`` of device time pass; None if none came."""

    @abstractmethod
    def settle(self, s: float) -> None:
        """Let ``s`` seconds of device time pass."""

    def close(self) -> None:
        """Stop the device. Idempotent."""


class InProcessDevice(Device):
    """The emulated firmware, stepped in device time (1 ms steps)."""

    def __init__(self, argv: list[str]) -> None:
        super().__init__()
        self.fw = emulator_from_args(_parser().parse_args(argv)).firmware
        self.dec = P.Decoder()
        self.t_us = 0
        self._dseq = 0  # the device's frame counter (the emulator's pty loop keeps its own)
        self._next_hb = HEARTBEAT_US

    def write(self, data: bytes) -> None:
        for pkt in self.dec.feed(data):
            self.fw.receive(pkt)
        self._collect()

    def _collect(self) -> None:
        out = self.fw.outbox
        while out:  # through the codec, as a host would read them
            msg, t_us = out.popleft()
            self.received += P.Decoder().feed(P.encode(msg, self._dseq, t_us))
            self._dseq = (self._dseq + 1) & 0xFFFF

    def _step(self) -> None:
        self.t_us += 1000
        self.fw.advance(self.t_us)
        if self.heartbeat and self.t_us >= self._next_hb:
            self._next_hb = self.t_us + HEARTBEAT_US
            self.fw.receive(P.Packet(0, 0, P.Heartbeat()))
        self._collect()

    def wait_for(self, pred: Pred, within_s: float, since: int | None = None) -> P.Packet | None:
        i = self.mark() if since is None else since
        end = self.t_us + int(within_s * 1e6)
        while True:
            for p in self.received[i:]:
                if pred(p):
                    return p
            i = len(self.received)
            if self.t_us >= end:
                return None
            self._step()

    def settle(self, s: float) -> None:
        end = self.t_us + int(s * 1e6)
        while self.t_us < end:
            self._step()


class ProgramDevice(Device):
    """A device program on a pseudo-terminal (``docs/protocol.md``, section 11)."""

    realtime = True
    SLACK = 4.0  # wall-clock limit = SLACK x the device time asked for + MARGIN_S
    MARGIN_S = 3.0

    def __init__(self, command: list[str], argv: list[str]) -> None:
        super().__init__()
        self.cond = threading.Condition()
        self.proc = subprocess.Popen(command + argv, stdout=subprocess.PIPE, text=True)
        path = self._first_line(10.0)
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)
        self.wlock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=f, daemon=True) for f in (self._reader, self._beater)]
        for t in self._threads:
            t.start()

    def _first_line(self, timeout_s: float) -> str:
        r, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline().strip() if r else ""
        if not line.startswith("/"):
            self.proc.kill()
            raise RuntimeError(f"device program printed {line!r}, not its pty path, within {timeout_s} s")
        return line

    def write(self, data: bytes) -> None:
        with self.wlock:
            os.write(self.fd, data)

    def _reader(self) -> None:
        dec = P.Decoder()
        while not self._stop.is_set():
            r, _, _ = select.select([self.fd], [], [], 0.05)
            if not r:
                continue
            try:
                data = os.read(self.fd, 4096)
            except OSError:
                return
            pkts = dec.feed(data)
            if pkts:
                with self.cond:
                    self.received += pkts
                    self.cond.notify_all()

    def _beater(self) -> None:
        while not self._stop.wait(HEARTBEAT_US / 1e6):
            if self.heartbeat:
                try:  # under the last command's seq: the tests read `seq` after a command,
                    # and HEARTBEAT is not acked, so a repeated number names nothing
                    with self.cond:
                        self.write(P.encode(P.Heartbeat(), self.seq, 0))
                except OSError:
                    return

    def send(self, msg: P.Message, seq: int | None = None) -> int:
        with self.cond:  # the heartbeat thread numbers frames too
            return super().send(msg, seq)

    def wait_for(self, pred: Pred, within_s: float, since: int | None = None) -> P.Packet | None:
        deadline = time.monotonic() + within_s * self.SLACK + self.MARGIN_S
        with self.cond:
            i = len(self.received) if since is None else since
            while True:
                for p in self.received[i:]:
                    if pred(p):
                        return p
                i = len(self.received)
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)

    def mark(self) -> int:
        with self.cond:
            return len(self.received)

    def settle(self, s: float) -> None:
        self._stop.wait(s)  # real time is the device's time: nothing to wait on but the clock

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        try:
            os.close(self.fd)
        except OSError:
            pass
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def external_command() -> list[str] | None:
    """The external device program: ``$TEAPLUCK_DEVICE_EXE``, else the C
    firmware's host build if it was built; None if neither."""
    env = os.environ.get(ENV, "").strip()
    if env:
        return shlex.split(env)
    if FIRMWARE_EXE.is_file() and os.access(FIRMWARE_EXE, os.X_OK):
        return [str(FIRMWARE_EXE)]
    return None


EMULATOR_PROGRAM = [sys.executable, "-m", "teapluck.drivers.emulator"]
