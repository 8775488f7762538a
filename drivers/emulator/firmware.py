"""The finger's firmware behaviour, with no I/O: protocol, watchdog, ADC
sampling, motor commands and the guarded close (:mod:`..guard`) over the
shared physical model :mod:`..physics`, driven by device time, so it can be
unit-tested exactly. It speaks protocol versions 1 and 2; ``protocol=1``
makes it a version 1 device, as the boards before version 2 are.

The emulated world has one stem at a time between the jaws: a fresh one is
drawn (seeded) each time the grippers open fully after having been closed, so
the host's plucking cycle finds a stem every time, as on a real bush.
"""
from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np

from teapluck.drivers import protocol as P
from teapluck.drivers.guard import DeviceGuard, GuardEnd, GuardError, Overforce
from teapluck.drivers.physics import FingerParams, FingerPhysics, Stem, StemDistribution

FIRMWARE_NAME = "teapluck-emu"
FIRMWARE_VERSIONS = {1: (1, 0, 0), 2: (2, 0, 0)}  # by the highest protocol version spoken
FIRMWARE_VERSION = FIRMWARE_VERSIONS[P.PROTOCOL_VERSION]
WATCHDOG_US = 250_000
STALL_FORGIVE_US = 20_000  # a gap between emulator cycles longer than this is the OS, not the host
MAX_RATE_HZ = 2000
PERIOD_US_MAX = 0xFFFF  # FORCE's period_us is a u16: below 16 Hz it says 65 535 (protocol, section 5)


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
