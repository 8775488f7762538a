"""The finger's firmware, emulated behind a real serial link.

No hardware is here, so the STM32 firmware runs in this process instead:
:class:`Firmware` is its behaviour (protocol, watchdog, ADC sampling, motor
commands) over the shared physical model :mod:`.physics`, with no I/O and
driven by device time, so it can be unit-tested exactly. :class:`Emulator`
puts it on one end of a pseudo-terminal pair, on a thread of its own that runs
in real time like a firmware does, with fault injection on the link
(corruption, dropped frames, latency and jitter, a disconnect) and on the
device (stuck sensor, stalled motor, sensor drift, via :class:`FingerParams`).
The host driver opens the other end (:attr:`Emulator.port`) exactly as it
would open ``/dev/ttyACM0``. It speaks protocol versions 1 and 2 (the guarded
close and the force limit of :mod:`.guard`, in the ADC tick); ``protocol=1``
makes it a version 1 device, as the boards before version 2 are.

The emulated world has one stem at a time between the jaws: a fresh one is
drawn (seeded) each time the grippers open fully after having been closed, so
the host's plucking cycle finds a stem every time, as on a real bush.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import select
import signal
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from teapluck.drivers import protocol as P
from teapluck.vocab.exits import EXIT_FAIL, EXIT_OK, EXIT_USAGE, STOP_SIGNALS, signal_exit
from teapluck.vocab.terminal import add_conventions, exit_epilog, setup_logging
from teapluck.drivers.guard import DeviceGuard, GuardEnd, GuardError, Overforce
from teapluck.drivers.physics import FingerParams, FingerPhysics, Stem, StemDistribution
from teapluck.vocab.events import MOTORS

FIRMWARE_NAME = "teapluck-emu"
FIRMWARE_VERSIONS = {1: (1, 0, 0), 2: (2, 0, 0)}  # by the highest protocol version spoken
FIRMWARE_VERSION = FIRMWARE_VERSIONS[P.PROTOCOL_VERSION]
WATCHDOG_US = 250_000
STALL_FORGIVE_US = 20_000  # a gap between emulator cycles longer than this is the OS, not the host
MAX_RATE_HZ = 2000
PERIOD_US_MAX = 0xFFFF  # FORCE's period_us is a u16: below 16 Hz it says 65 535 (protocol, section 5)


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


class Firmware:
    """The device's behaviour, stepped by :meth:`advance` to a device time
    (µs) and fed host packets by :meth:`receive`; frames to send collect in
    :attr:`outbox` as (message, time_us). Not thread-safe (one owner)."""

    def __init__(self, params: FingerParams, rng: np.random.Generator, *,
                 stem: Stem | None = None, stems: StemDistribution | None = StemDistribution(),
                 no_stem: bool = False, protocol: int = P.PROTOCOL_VERSION) -> None:
        if protocol not in P.PROTOCOL_VERSIONS:
            raise ValueError(f"protocol {protocol}: the emulator speaks {P.PROTOCOL_VERSIONS}")
        self.params = params
        self.rng = rng
        self.physics = FingerPhysics(params, np.random.default_rng(rng.integers(2**63)))
        self.max_protocol = protocol  # the highest version this device speaks
        self.version = 0  # the session's version (0: none yet)
        self.guard = DeviceGuard(self.physics, None)
        self.rx_malformed = 0  # frames of a version this device does not speak
        self._fixed_stem, self._stems, self._no_stem = stem, stems, no_stem
        self.outbox: deque[tuple[P.Message, int]] = deque()
        self.session = False
        self.latched: str | None = None
        self.watchdog_trips = 0
        self.last_rx_us = 0
        self.max_quiet_us = 0  # the longest gap between host frames in a session, as the watchdog counts it
        self.now_us = 0
        self.history: list[dict] = []  # what happened to each stem (ground truth)
        self.rx_crc_errors = 0
        self._last_cmd: tuple[int, P.Message] | None = None
        self._was_closed = False
        self.set_rate(1000, 100)
        self._load_stem()

    # -- configuration -------------------------------------------------------
    def set_rate(self, force_hz: int, status_hz: int) -> None:
        """New rates from the next ADC tick on (the sample grid is kept, a
        partly filled batch is sent as it is)."""
        first = not hasattr(self, "period_us")
        if not first and getattr(self, "_batch", None) and self.session:
            self.outbox.append((self._force_frame(), self._batch_t0))
        self.force_hz, self.status_hz = force_hz, status_hz
        self.period_us = max(1, round(1e6 / force_hz))
        self.substeps = max(1, math.ceil(self.period_us / 1000))  # physics dt <= 1 ms
        self.batch = max(1, math.ceil(force_hz / 1000))  # <= 1000 force frames/s
        self.status_period_us = round(1e6 / status_hz)
        if first:
            self.next_sample_us = self.period_us
            self.next_status_us = self.status_period_us
        self._batch: list[tuple[int, float]] = []
        self._batch_t0 = 0

    def _force_frame(self) -> P.Force:
        """The batch as a FORCE frame; ``period_us`` capped at its u16 range."""
        return P.Force(min(self.period_us, PERIOD_US_MAX), tuple(self._batch))

    def _load_stem(self) -> None:
        if self._no_stem:
            stem = None
        elif self._fixed_stem is not None:
            stem = self._fixed_stem
        else:
            stem = self._stems.draw(self.rng) if self._stems is not None else None
        self.physics.load_stem(stem)

    # -- time ------------------------------------------------------------------
    def advance(self, now_us: int) -> None:
        """Run ADC ticks (physics, sampling, status, watchdog) up to ``now_us``."""
        ph = self.physics
        dt = self.period_us / self.substeps / 1e6
        while self.next_sample_us <= now_us:
            t = self.next_sample_us
            for _ in range(self.substeps):
                ph.step(dt)
            self.now_us = t
            if self.session and self.latched != "watchdog" and t - self.last_rx_us > WATCHDOG_US:
                self._trip_watchdog(t)
            raw = ph.read_raw()
            newtons = ph.newtons(raw)
            if not self._batch:
                self._batch_t0 = t
            self._batch.append((raw, newtons))
            if len(self._batch) >= self.batch:
                if self.session:
                    self.outbox.append((self._force_frame(), self._batch_t0))
                self._batch = []
            if self.session and self.version >= 2:
                self._guard_tick(raw, newtons, t)
            if t >= self.next_status_us:
                self.next_status_us += self.status_period_us
                if self.session:
                    self.outbox.append((self.status(), t))
            self._stem_policy()
            self.next_sample_us += self.period_us
        self.now_us = max(self.now_us, now_us)

    def _stem_policy(self) -> None:
        open_mm = self.params.gap_open_mm
        up, low = self.physics.gaps_mm()
        if min(up, low) < open_mm - 0.5:
            self._was_closed = True
        elif self._was_closed and up >= open_mm - 0.01 and low >= open_mm - 0.01:
            self._was_closed = False
            if self.physics.stem is not None:
                self.history.append({"outcome": self.physics.state.outcome,
                                     "diameter_mm": self.physics.stem.diameter_mm,
                                     "t_us": self.now_us})
            self._load_stem()

    def feed(self, t_us: int) -> None:
        """The host was heard from at ``t_us``: the watchdog starts again
        (and the gap it closes is counted in :attr:`max_quiet_us`)."""
        if self.session and self.latched is None and t_us - self.last_rx_us > self.max_quiet_us:
            self.max_quiet_us = t_us - self.last_rx_us
        self.last_rx_us = max(self.last_rx_us, t_us)

    def _trip_watchdog(self, t: int) -> None:
        self.physics.estop()
        self.latched = "watchdog"
        self.watchdog_trips += 1
        self.outbox.append((P.Fault(P.FLT["watchdog"], 0,
                                    f"no host frame for {WATCHDOG_US // 1000} ms: motors stopped, grippers open"), t))
        self._guard_done(self.guard.cancel(), t)

    def _guard_tick(self, raw: int, newtons: float, t: int) -> None:
        """Version 2, every ADC tick: the force limit, then the guarded close."""
        for r in self.guard.tick(raw, newtons):
            if isinstance(r, Overforce):
                self.latched = self.latched or "overforce"
                self.outbox.append((P.Fault(P.FLT["overforce"], 0, r.message), t))
            else:
                self._guard_done(r, t)

    def _guard_done(self, end: GuardEnd | None, t: int) -> None:
        if end is not None:
            self.outbox.append((P.GuardDone(P.GRD[end.reason], end.raw, end.newtons, end.positions), t))

    def _cancel_guard(self, motors: tuple[int, ...] | None = None) -> None:
        self._guard_done(self.guard.cancel(motors), self.now_us)

    def status(self) -> P.Status:
        return P.Status(tuple(
            (m.position, (P.MOVING if m.moving else 0) | (P.STALLED if m.stalled else 0)
             | (P.LIMIT if m.limit else 0))
            for m in self.physics.motor_states()))

    # -- the host --------------------------------------------------------------
    def receive(self, pkt: P.Packet, at_us: int | None = None) -> None:
        """Act on one host packet (already CRC-checked) that arrived at
        ``at_us`` (default: the firmware's time). A valid host frame, and
        nothing else, feeds the watchdog (protocol, section 4)."""
        msg = pkt.msg
        if msg.VERSION > self.max_protocol:  # a type this device's codec does not know
            self.rx_malformed += 1
            return
        self.feed(self.now_us if at_us is None else max(self.now_us, at_us))
        if isinstance(msg, P.Hello):
            self._hello(msg.protocol)
            return
        if isinstance(msg, (P.Heartbeat,)):
            return
        if isinstance(msg, P.Ping):
            self.outbox.append((P.Pong(msg.token), self.now_us))
            return
        if not msg.ACKED:  # a device->host type sent to the device
            self.outbox.append((P.Nak(pkt.seq, msg.TYPE, P.ERR["unknown_type"]), self.now_us))
            return
        if self._last_cmd is not None and self._last_cmd[0] == pkt.seq:
            self.outbox.append((self._last_cmd[1], self.now_us))  # a retransmission: answer again
            return
        err = self._execute(msg) if self.session else "no_session"
        reply: P.Message = (P.Ack(pkt.seq, msg.TYPE) if err is None
                            else P.Nak(pkt.seq, msg.TYPE, P.ERR[err]))
        self._last_cmd = (pkt.seq, reply)
        self.outbox.append((reply, self.now_us))

    def _hello(self, version: int) -> None:
        """Version negotiation (protocol, section 3): a v1 device starts a
        session only on its own version; a v2 device on 1 or 2, in the lower."""
        mine = self.max_protocol
        agreed = min(version, mine) if mine >= 2 and version >= 1 else mine
        self.outbox.append((P.HelloReply(agreed, *FIRMWARE_VERSIONS[mine], MAX_RATE_HZ,
                                         int(self.params.max_speed), self.params.adc_bits,
                                         FIRMWARE_NAME), self.now_us))
        if version == agreed and version in P.PROTOCOL_VERSIONS:
            self.session, self.latched, self._last_cmd = True, None, None
            self.version = version
            self.guard.reset(P.DEFAULT_FORCE_LIMIT_N if version >= 2 else None)
            self.physics.stop()

    def _execute(self, msg: P.Message) -> str | None:
        ph, vmax = self.physics, self.params.max_speed
        speed = getattr(msg, "speed", 0.0)
        if msg.VERSION > self.version:
            return "protocol_version"
        if not all(math.isfinite(v) for v in dataclasses.astuple(msg) if isinstance(v, float)):
            return "bad_value"
        if abs(speed) > vmax + 1e-3:
            return "speed_range"
        motion = isinstance(msg, (P.MoveToMsg, P.VelocityMsg, P.SyncPullMsg, P.HomeMsg, P.GuardedCloseMsg))
        if motion and self.latched:
            return "fault_latched"
        if isinstance(msg, P.MoveToMsg):
            if msg.motor > 2:
                return "bad_motor"
            if not 0 <= msg.position <= (self.params.gap_open_mm + self.params.max_lift_mm) * self.params.steps_per_mm:
                return "position_range"
            self._cancel_guard((msg.motor,))
            ph.move_to(msg.motor, msg.position, msg.speed)
        elif isinstance(msg, P.VelocityMsg):
            if msg.mask & ~0b111:
                return "bad_motor"
            self._cancel_guard(_motors(msg.mask))
            for i in range(3):
                if msg.mask >> i & 1:
                    ph.set_velocity(i, msg.speed)
        elif isinstance(msg, P.SyncPullMsg):
            self._cancel_guard((0, 1))
            ph.sync_pull(msg.steps, msg.speed)
        elif isinstance(msg, P.StopMsg):
            if msg.mask & ~0b111:
                return "bad_motor"
            self._cancel_guard(_motors(msg.mask))
            ph.stop(_motors(msg.mask))
        elif isinstance(msg, P.EStopMsg):
            self._cancel_guard()
            ph.estop()
        elif isinstance(msg, P.HomeMsg):
            self._cancel_guard()
            ph.home(msg.speed)
        elif isinstance(msg, P.GuardedCloseMsg):
            if msg.mask & ~0b101 or not msg.mask:
                return "bad_motor"
            try:
                self._guard_done(self.guard.start(_motors(msg.mask), msg.speed, msg.force_n), self.now_us)
            except GuardError as e:
                return e.code
        elif isinstance(msg, P.SetForceLimitMsg):
            try:
                self.guard.set_limit(msg.limit_n)
            except GuardError as e:
                return e.code
        elif isinstance(msg, P.ClearFaultMsg):
            if self.latched == "watchdog" or (self.latched == "overforce" and not self.guard.clear()):
                return "fault_latched"
            self.latched = None
        elif isinstance(msg, P.TareMsg):
            ph.tare()
        elif isinstance(msg, P.SetCalibrationMsg):
            if msg.counts_per_newton <= 0:
                return "bad_value"
            ph.set_calibration(msg.counts_per_newton, msg.zero_counts)
        elif isinstance(msg, P.SetRateMsg):
            if not (10 <= msg.force_hz <= MAX_RATE_HZ and 1 <= msg.status_hz <= 200):
                return "rate_range"
            self.set_rate(msg.force_hz, msg.status_hz)
        else:  # pragma: no cover - every ACKED type is handled above
            return "unknown_type"
        return None


def _motors(mask: int) -> tuple[int, ...]:
    return tuple(i for i in range(3) if mask >> i & 1)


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


# -- command line -----------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="teapluck-device-sim",
        description="Emulate the finger's firmware on a pseudo-terminal; connect with "
                    "teapluck-run --port <printed path>.",
        epilog=exit_epilog({EXIT_OK: "stopped by a signal or Ctrl-C", EXIT_FAIL: "the emulator failed",
                            EXIT_USAGE: "bad input (an option)"}))
    add_conventions(ap)
    ap.add_argument("--seed", type=int, default=0, help="seed of the simulated stems and noise (default 0)")
    ap.add_argument("--link", metavar="PATH", help="also make a symlink PATH -> the pty")
    ap.add_argument("--no-stem", action="store_true", help="nothing between the jaws")
    ap.add_argument("--stem-diameter", type=float, metavar="MM", help="always this stem diameter")
    g = ap.add_argument_group("link faults")
    g.add_argument("--corrupt", type=float, default=0.0, metavar="P", help="per-byte corruption probability")
    g.add_argument("--drop", type=float, default=0.0, metavar="P", help="per-frame drop probability")
    g.add_argument("--latency-ms", type=float, default=0.0, metavar="MS", help="delay of every frame, ms")
    g.add_argument("--jitter-ms", type=float, default=0.0, metavar="MS", help="random extra delay, ms")
    g.add_argument("--disconnect-at", type=float, metavar="S", help="pull the cable at S seconds")
    g = ap.add_argument_group("device faults")
    g.add_argument("--stuck-sensor-at", type=float, metavar="S", help="the gauge freezes at S seconds")
    g.add_argument("--stall-motor", choices=MOTORS, help="this motor stalls (from --stall-at on)")
    g.add_argument("--stall-at", type=float, default=0.0, metavar="S", help="when --stall-motor stalls, s (0)")
    g.add_argument("--drift", type=float, default=0.0, metavar="COUNTS_PER_S", help="sensor offset drift")
    g.add_argument("--noise", type=float, default=FingerParams.noise_counts, metavar="COUNTS",
                   help=f"gauge noise, raw counts 1 sigma (default {FingerParams.noise_counts:g})")
    ap.add_argument("--protocol", type=int, choices=P.PROTOCOL_VERSIONS, default=P.PROTOCOL_VERSION,
                    help="the highest protocol version the device speaks (1: a version 1 device)")
    return ap


def emulator_from_args(args: argparse.Namespace) -> Emulator:
    params = FingerParams(stuck_sensor_at_s=args.stuck_sensor_at, stalled_motor=args.stall_motor,
                          stall_at_s=args.stall_at, drift_counts_per_s=args.drift,
                          noise_counts=args.noise)
    faults = LinkFaults(args.corrupt, args.drop, args.latency_ms, args.jitter_ms, args.disconnect_at)
    stem = Stem(diameter_mm=args.stem_diameter) if args.stem_diameter else None
    return Emulator(params, stem, args.seed, faults, no_stem=args.no_stem,
                    protocol=getattr(args, "protocol", P.PROTOCOL_VERSION))


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    setup_logging(args, "teapluck-device-sim")
    emu = emulator_from_args(args)
    port = emu.open_pty()
    if args.link:
        try:
            os.unlink(args.link)
        except FileNotFoundError:
            pass
        os.symlink(port, args.link)
    stop = threading.Event()
    # Explicitly: a process started in the background by a shell inherits
    # SIGINT as *ignored*, and Python then never raises KeyboardInterrupt.
    for sg in STOP_SIGNALS:
        signal.signal(sg, lambda signum, frame: _on_stop_signal(stop, signum))
    emu.start()
    print(port, flush=True)
    try:
        while not stop.wait(0.5):
            if emu.error is not None:
                return EXIT_FAIL
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
        if args.link:
            try:
                os.unlink(args.link)
            except OSError:
                pass
    fw = emu.firmware
    try:
        print(f"stopped: {len(fw.history)} stems, watchdog trips {fw.watchdog_trips}, "
              f"{emu.counters}", flush=True)
    except OSError:  # nobody reads our output any more (a closed pipe): nothing to say it to
        pass
    return EXIT_OK


SHUTDOWN_GRACE_S = 3.0


def _on_stop_signal(stop: threading.Event, signum: int) -> None:
    """A stop signal ends the process, always: the first one asks the loop to
    stop and gives the shutdown ``SHUTDOWN_GRACE_S`` (after which the process
    exits anyway: a blocked write to an unread pipe must not keep it alive);
    a second one exits at once."""
    if stop.is_set():
        os._exit(signal_exit(signum))
    stop.set()

    def exit_later() -> None:
        if not threading.Event().wait(SHUTDOWN_GRACE_S):
            os._exit(signal_exit(signum))

    threading.Thread(target=exit_later, name="shutdown-guard", daemon=True).start()


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
