"""The emulated firmware behind a real serial link: :class:`Emulator` puts
a :class:`~.firmware.Firmware` on one end of a pseudo-terminal pair, on a
thread of its own that runs in real time like a firmware does, with fault
injection on the link (:class:`LinkFaults`: corruption, dropped frames,
latency and jitter, a disconnect). The host driver opens the other end
(:attr:`Emulator.port`) exactly as it would open ``/dev/ttyACM0``; device
faults (stuck sensor, stalled motor, drift) come in through
:class:`~teapluck.drivers.physics.FingerParams`.
"""
from __future__ import annotations

import os
import select
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from teapluck.drivers import protocol as P
from teapluck.drivers.emulator.firmware import STALL_FORGIVE_US, Firmware
from teapluck.drivers.physics import FingerParams, FingerPhysics, Stem, StemDistribution


@dataclass(frozen=True)
class LinkFaults:
    """Faults of the wire between host and device.

    ``corrupt_rate``: probability that a byte has one bit flipped (both
    directions). ``drop_rate``: probability that a device frame is lost
    (the host sees a sequence gap). ``latency_ms`` + ``jitter_ms`` (1 sigma,
    in-order): delay of every frame each way. ``disconnect_at_s``: the cable
    is pulled at that device time (the pty closes; the firmware runs on and
    its watchdog makes it safe)."""

    corrupt_rate: float = 0.0
    drop_rate: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    disconnect_at_s: float | None = None


class Emulator:
    """The firmware on a pseudo-terminal, in real time, on its own thread.

    ``with Emulator(seed=1) as emu: SerialFinger(emu.port, clock)`` -- the
    context manager starts and stops it. :meth:`wait_for` waits (on a
    condition, not a sleep) until a predicate on the firmware holds.
    """

    def __init__(self, params: FingerParams | None = None, stem: Stem | None = None, seed: int = 0,
                 faults: LinkFaults | None = None, *, stems: StemDistribution | None = StemDistribution(),
                 no_stem: bool = False, protocol: int = P.PROTOCOL_VERSION) -> None:
        rng = np.random.default_rng(seed)
        self.params = params or FingerParams()
        self.faults = faults or LinkFaults()
        self.firmware = Firmware(self.params, np.random.default_rng(rng.integers(2**63)),
                                 stem=stem, stems=stems, no_stem=no_stem, protocol=protocol)
        self._frng = np.random.default_rng(rng.integers(2**63))  # link faults
        self.cond = threading.Condition()
        self._decoder = P.Decoder()
        self._seq = 0
        self._tx: deque[tuple[int, bytes]] = deque()  # (release ns, bytes)
        self._rx: deque[tuple[int, bytes]] = deque()
        self._tx_last = self._rx_last = 0
        self._pending_out = b""
        self._master: int | None = None
        self._slave: int | None = None
        self.port: str | None = None
        self.disconnected = False
        self._disconnect_req = False
        self.counters = {"frames_out": 0, "frames_dropped": 0, "bytes_corrupted": 0,
                         "tx_overflow_bytes": 0, "frames_in": 0,
                         # the longest gap between host frames (Firmware.max_quiet_us)
                         "max_host_silence_us": 0}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._t0 = 0
        self._last_cycle_ns = 0
        self.error: BaseException | None = None

    @property
    def physics(self) -> FingerPhysics:
        return self.firmware.physics

    def set_load(self, newtons: float) -> None:
        """Hang a reference weight of ``newtons`` on the gauge (0: none), as
        an operator does during force calibration; takes effect from the
        next ADC tick."""
        with self.cond:
            self.physics.external_force_n = float(newtons)

    # -- lifecycle ---------------------------------------------------------------
    def open_pty(self) -> str:
        """Open the pseudo-terminal pair; returns the device path for the host."""
        if self.port is None:
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)  # no echo, no line discipline until the host opens it
            os.set_blocking(self._master, False)
            self.port = os.ttyname(self._slave)
        return self.port

    def start(self) -> "Emulator":
        self.open_pty()
        if self._thread is None:
            self._t0 = time.monotonic_ns()
            self._thread = threading.Thread(target=self._run, name="teapluck-emulator", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the firmware thread and close the pty. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._close_pty()

    def disconnect(self) -> None:
        """Pull the cable now: the emulator's thread closes the pty (only that
        thread touches its descriptors, so a closed number is never reused
        under it)."""
        self._disconnect_req = True

    def __enter__(self) -> "Emulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def device_us(self) -> int:
        return (time.monotonic_ns() - self._t0) // 1000

    def wait_for(self, pred: Callable[[Firmware], bool], timeout: float = 5.0) -> bool:
        """Wait until ``pred(firmware)`` holds (checked under the lock after
        every firmware tick); False on timeout."""
        with self.cond:
            return self.cond.wait_for(lambda: pred(self.firmware), timeout)

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        if self._master is not None:
            self.disconnected = True
        self._master = self._slave = None

    # -- the loop -------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._cycle()
        except Exception as e:  # pragma: no cover - surfaced through .error, not printed
            self.error = e
            self._close_pty()

    def _cycle(self) -> None:
        fw, fl = self.firmware, self.faults
        now_ns = time.monotonic_ns()
        now_us = (now_ns - self._t0) // 1000
        # Read what the host sent *before* catching the firmware up to now: a
        # real MCU sees bytes as they arrive, but this thread may have been
        # descheduled for a while, and bytes that waited in the pty must not
        # count as a silent host (a false watchdog trip).
        # Only a valid frame among them feeds the watchdog (garbage does not).
        self._read_pending(now_ns)
        stalled_us = (now_ns - self._last_cycle_ns) // 1000 - STALL_FORGIVE_US if self._last_cycle_ns else 0
        self._last_cycle_ns = now_ns
        with self.cond:
            if fw.session and stalled_us > 0:
                # This thread (and with it, in one process, the host) was
                # descheduled: the watchdog does not count time the
                # emulated firmware itself did not run.
                fw.last_rx_us += stalled_us
            if not self.disconnected and (self._disconnect_req or (
                    fl.disconnect_at_s is not None and now_us >= fl.disconnect_at_s * 1e6)):
                self._close_pty()
            while self._rx and self._rx[0][0] <= now_ns:
                for pkt in self._decoder.feed(self._rx.popleft()[1]):
                    self.counters["frames_in"] += 1
                    fw.receive(pkt, now_us)
            fw.rx_crc_errors = self._decoder.crc_errors
            fw.advance(now_us)
            self.counters["max_host_silence_us"] = fw.max_quiet_us
            while fw.outbox:
                msg, t_us = fw.outbox.popleft()
                self._queue_frame(msg, t_us, now_ns)
            self.cond.notify_all()
        master = self._master
        if master is None:
            self._stop.wait(0.0005)
            return
        self._flush(master, now_ns)
        wake = (fw.next_sample_us * 1000 + self._t0) - time.monotonic_ns()
        for q in (self._tx, self._rx):
            if q:
                wake = min(wake, q[0][0] - time.monotonic_ns())
        try:
            r, _, _ = select.select([master], [], [], max(0.0, min(wake / 1e9, 0.002)))
            if r:
                data = os.read(master, 4096)
                if data:
                    self._rx.append((self._release(now_ns, "rx"), self._corrupt(data)))
        except OSError:  # the host side hung up: a pty master reads EIO; keep running
            self._stop.wait(0.001)

    def _read_pending(self, now_ns: int) -> bool:
        """Drain the pty without blocking; True if the host sent anything."""
        master = self._master
        if master is None or self.disconnected:
            return False
        got = False
        while True:
            try:
                data = os.read(master, 4096)
            except (BlockingIOError, OSError):
                return got
            if not data:
                return got
            got = True
            self._rx.append((self._release(now_ns, "rx"), self._corrupt(data)))

    def _release(self, now_ns: int, way: str) -> int:
        fl = self.faults
        if fl.latency_ms <= 0 and fl.jitter_ms <= 0:
            return now_ns
        d = max(0.0, fl.latency_ms + fl.jitter_ms * float(self._frng.normal())) * 1e6
        last = self._tx_last if way == "tx" else self._rx_last
        t = max(last, now_ns + int(d))
        if way == "tx":
            self._tx_last = t
        else:
            self._rx_last = t
        return t

    def _corrupt(self, data: bytes) -> bytes:
        rate = self.faults.corrupt_rate
        if rate <= 0:
            return data
        hits = np.nonzero(self._frng.random(len(data)) < rate)[0]
        if not len(hits):
            return data
        b = bytearray(data)
        for i in hits:
            b[i] ^= 1 << int(self._frng.integers(8))
        self.counters["bytes_corrupted"] += len(hits)
        return bytes(b)

    def _queue_frame(self, msg: P.Message, t_us: int, now_ns: int) -> None:
        frame = P.encode(msg, self._seq, t_us)
        self._seq = (self._seq + 1) & 0xFFFF
        if self.faults.drop_rate > 0 and self._frng.random() < self.faults.drop_rate:
            self.counters["frames_dropped"] += 1
            return
        self.counters["frames_out"] += 1
        self._tx.append((self._release(now_ns, "tx"), self._corrupt(frame)))

    def _flush(self, master: int, now_ns: int) -> None:
        out = bytearray(self._pending_out)
        while self._tx and self._tx[0][0] <= now_ns:
            out += self._tx.popleft()[1]
        if not out:
            return
        try:
            n = os.write(master, out)
        except BlockingIOError:
            n = 0
        except OSError:
            n = len(out)  # nobody at the other end: the bytes are lost, as on a real link
        rest = bytes(out[n:])
        if len(rest) > 65536:  # host not reading: a real USB CDC drops too
            self.counters["tx_overflow_bytes"] += len(rest)
            rest = b""
        self._pending_out = rest
