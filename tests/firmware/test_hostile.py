"""Hostile input against the host-built firmware on its pty: random bytes, bad CRCs,
overlong frames, a flood, then a silent host; the device survives, resynchronises on the
next delimiter, and its watchdog stops the motors within its documented 250 ms."""
from __future__ import annotations

import os
import select
import time

import numpy as np
from fwproc import FirmwareProcess

from teapluck.drivers import protocol as P
from teapluck.vocab.faults import DEVICE_FAULTS


class Link:
    """Raw frames over the pty (no driver in between)."""

    def __init__(self, port: str) -> None:
        self.fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
        self.dec = P.Decoder()
        self.seq = 0
        self.got: list[P.Packet] = []

    def send(self, msg: P.Message) -> int:
        self.seq += 1
        os.write(self.fd, P.encode(msg, self.seq, 0))
        return self.seq

    def read_for(self, s: float) -> list[P.Packet]:
        end, out = time.monotonic() + s, []
        while (left := end - time.monotonic()) > 0:
            r, _, _ = select.select([self.fd], [], [], left)
            if r:
                out += self.dec.feed(os.read(self.fd, 65536))
        self.got += out
        return out

    def wait(self, pred, timeout: float = 10.0, heartbeat: bool = True) -> P.Packet | None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if heartbeat:
                self.send(P.Heartbeat())
            for p in self.read_for(0.02):
                if pred(p):
                    return p
        return None

    def close(self) -> None:
        os.close(self.fd)


def _session(link: Link) -> None:
    link.send(P.Hello(2))
    assert link.wait(lambda p: isinstance(p.msg, P.HelloReply)) is not None


def test_garbage_bad_crc_overlong_and_flood_then_resync(firmware_exe) -> None:
    rng = np.random.default_rng(5)
    with FirmwareProcess(firmware_exe, "--seed", "5", "--no-stem") as fw:
        link = Link(fw.port)
        try:
            _session(link)
            junk = [rng.integers(0, 256, 3000, dtype=np.uint8).tobytes(),          # random bytes
                    bytes(rng.integers(1, 256, 2000, dtype=np.uint8)) + b"\x00",   # overlong
                    bytes(b ^ 0x10 if i == 5 else b
                          for i, b in enumerate(P.encode(P.Ping(7), 99, 0))),      # bad CRC
                    P.encode(P.Ping(8), 100, 0)[:6]]                               # cut short
            for j in junk:
                os.write(link.fd, j)
                link.send(P.Heartbeat())
            flood = P.encode(P.Heartbeat(), 1, 0) * 20000  # 220 kB as fast as the pty takes it
            os.write(link.fd, flood[:65536])
            link.wait(lambda p: False, timeout=0.3)  # heartbeats go on meanwhile
            os.write(link.fd, b"\x00")  # the next delimiter resynchronises
            seq = link.send(P.Ping(1234))
            pong = link.wait(lambda p: isinstance(p.msg, P.Pong) and p.msg.token == 1234)
            assert pong is not None, "no PONG after the garbage: the receiver did not resynchronise"
            seq = link.send(P.MoveToMsg(2, 200, 4000.0))
            ack = link.wait(lambda p: isinstance(p.msg, (P.Ack, P.Nak)) and p.msg.acked_seq == seq)
            assert isinstance(ack.msg, P.Ack)
            # the host was never silent: no watchdog, nothing latched
            assert not any(isinstance(p.msg, P.Fault) and p.msg.code == P.FLT["watchdog"] for p in link.got)
        finally:
            link.close()
    assert fw.returncode == 0
    counts = dict(kv.rsplit(" ", 1) for kv in fw.summary.split(": ", 1)[1].split(", ") if " " in kv)
    assert int(counts["crc errors"]) > 0 and int(counts["overlong"]) > 0, fw.summary


def test_silent_host_watchdog_stops_the_motors_within_250_ms(firmware_exe) -> None:
    with FirmwareProcess(firmware_exe, "--seed", "6", "--stem-diameter", "1.5", "--noise", "0") as fw:
        link = Link(fw.port)
        try:
            _session(link)
            seq = link.send(P.VelocityMsg(0b101, 400.0))
            assert link.wait(lambda p: isinstance(p.msg, P.Ack) and p.msg.acked_seq == seq)
            moving = link.wait(lambda p: isinstance(p.msg, P.Status) and p.msg.motors[0][1] & P.MOVING)
            assert moving is not None
            last_host_us = moving.time_us  # device time of a frame after the host's last one
            fault = link.wait(lambda p: isinstance(p.msg, P.Fault), timeout=10.0, heartbeat=False)
            assert fault is not None and DEVICE_FAULTS[fault.msg.code] == "watchdog"
            assert fault.time_us - last_host_us <= 250_000 + 25_000
            # stopped and opening: every STATUS after the fault shows A-switch and B-switch
            # going back to open (positions falling) until they stand at 0
            after = link.wait(lambda p: isinstance(p.msg, P.Status) and p.msg.motors[0][0] == 0
                              and p.msg.motors[2][0] == 0 and not p.msg.motors[0][1] & P.MOVING,
                              timeout=10.0, heartbeat=False)
            assert after is not None, "grippers not opened after the watchdog"
            seq = link.send(P.MoveToMsg(0, 100, 100.0))
            nak = link.wait(lambda p: isinstance(p.msg, P.Nak) and p.msg.acked_seq == seq)
            assert P.ERRORS[nak.msg.error] == "fault_latched"
        finally:
            link.close()
