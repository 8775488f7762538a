"""The emulator's pty loop feeds the watchdog on valid host frames only
(docs/protocol.md, section 4): bytes that make no frame must not keep it
alive. The loop is cycled by hand on a virtual clock (no thread), with the
host's bytes waiting in the pty before every cycle, as in a flood."""
from __future__ import annotations

import os
import types

import pytest

from teapluck.drivers.emulator import link as E
from teapluck.drivers import protocol as P


@pytest.fixture
def emu(monkeypatch):
    clock = {"ns": 0}
    monkeypatch.setattr(E, "time", types.SimpleNamespace(monotonic_ns=lambda: clock["ns"]))
    e = E.Emulator(seed=3, no_stem=True)
    e.open_pty()
    fd = os.open(e.port, os.O_RDWR | os.O_NOCTTY)
    os.set_blocking(fd, False)

    def run(data: bytes, ms: int) -> None:
        for _ in range(ms):
            clock["ns"] += 1_000_000
            os.write(fd, data)
            e._cycle()
            try:
                os.read(fd, 65536)  # the host reads what the device sent
            except BlockingIOError:
                pass

    e.run = run
    yield e
    os.close(fd)
    e.stop()


def test_a_flood_of_garbage_does_not_feed_the_watchdog(emu) -> None:
    emu.run(P.encode(P.Hello(2), 1, 0), 1)
    assert emu.firmware.session
    good = P.encode(P.Heartbeat(), 2, 0)
    emu.run(bytes(range(1, 60)) + b"\x00" + good[:3] + bytes([good[3] ^ 0x10]) + good[4:], 400)
    assert emu.firmware.latched == "watchdog", "garbage kept the watchdog fed"


def test_valid_frames_do_feed_it(emu) -> None:
    emu.run(P.encode(P.Hello(2), 1, 0), 1)
    emu.run(P.encode(P.Heartbeat(), 2, 0), 400)
    assert emu.firmware.session and emu.firmware.latched is None
