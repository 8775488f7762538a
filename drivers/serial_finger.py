"""The real finger over a serial link (pyserial), speaking :mod:`.protocol`.

``SerialFinger(url, clock)`` takes a device path (``/dev/ttyACM0``, a pty of
the emulator) or any pyserial URL (``loop://``, ``socket://host:port``,
``rfc2217://host:port``). It behaves like the simulated finger: the same
events (force samples, motor status, device faults, link lost) pushed into the
sink, the same command semantics. Threads:

* the *reader* decodes frames, counts CRC errors and sequence gaps, stamps
  every event with the injected clock when it is decoded, and never dies on
  bad bytes; a read error (cable pulled, device reset) becomes exactly one
  :class:`LinkLost` event;
* the *heartbeat* thread writes a HEARTBEAT when the host has written
  nothing for ``heartbeat_s`` (25 ms: ten per period of the device's 250 ms
  watchdog, which only valid frames feed, so a noisy link may lose a few),
  so a host that hangs makes the device safe on its own. The reader sends
  one too when it finds the link that quiet: in one Python
  process with camera and vision threads, a thread that sleeps 25 ms can wait
  a long time for the interpreter lock on a loaded machine (measured:
  ``benchmarks/README.md``), while the reader,
  woken by every force frame, runs all the time -- and a reader that is
  starved too means stale force, which the core already faults on.

Commands are acknowledged: ``send`` writes the frame and waits for the ACK,
retransmitting the same sequence number on a lost frame (the device answers a
repeat without executing it twice); a NAK or silence is a
:class:`FingerCommandError`. Commands go one at a time, except ESTOP: it is
written at once, never queued behind another command's retries.

One host per finger: the port is locked for the session
(:mod:`.port_lock`); a second host gets "port in use by PID N".

The handshake settles the protocol version (``docs/protocol.md``, section 3):
version 2 where the device speaks it (the guarded close, the device's force
limit, set from ``force_limit_n`` in the session set-up), else version 1.
:attr:`SerialFinger.protocol` is the session's version.

One file, because it is one driver: the reader, the heartbeat and the
command path share one session's state (the port, the sequence numbers, the
pending ACK, the link's counters) and its locks.
"""
from __future__ import annotations

import contextlib
import errno
import math
import threading
import time

import serial
import serial.tools.list_ports

from teapluck.drivers import protocol as P
from teapluck.drivers.finger import EventSink, Finger, FingerCommandError, FingerConnectError
from teapluck.drivers.emulator.url import register as register_emulator_url
from teapluck.drivers.link_guard import RESTART_BACK_US, TypedDecoder, check_hello_limits, check_url
from teapluck.drivers.port_lock import PortInUse, PortLock
from teapluck.vocab.clock import Clock
from teapluck.vocab.commands import (
    ClearFault,
    Command,
    EmergencyStop,
    GuardedClose,
    Home,
    MoveTo,
    SetCalibration,
    SetForceLimit,
    SetRate,
    Stop,
    SyncPull,
    Tare,
    Velocity,
)
from teapluck.vocab.events import (
    MOTORS,
    DeviceFault,
    ForceSample,
    GuardDone,
    LinkLost,
    MotorState,
    MotorStatus,
)
from teapluck.vocab.faults import DEVICE_FAULTS

register_emulator_url()  # --port teapluck-emu://?seed=1: the emulator in this process (drivers/emulator/url.py)

DIALOUT_HINT = ("add your user to the dialout group: `sudo usermod -aG dialout $USER`, "
                "then log out and in again")


def list_ports() -> list[tuple[str, str]]:
    """Candidate serial ports as (device, description), sorted by device."""
    return sorted((p.device, p.description or "") for p in serial.tools.list_ports.comports())


def command_to_message(cmd: Command) -> P.Message:
    """A finger command as its wire message."""
    def mask(motors: tuple[str, ...]) -> int:
        return sum(1 << MOTORS.index(m) for m in motors)

    if isinstance(cmd, MoveTo):
        return P.MoveToMsg(MOTORS.index(cmd.motor), int(cmd.position), float(cmd.speed))
    if isinstance(cmd, Velocity):
        return P.VelocityMsg(mask(cmd.motors), float(cmd.speed))
    if isinstance(cmd, SyncPull):
        return P.SyncPullMsg(int(cmd.steps), float(cmd.speed))
    if isinstance(cmd, Stop):
        return P.StopMsg(mask(cmd.motors))
    if isinstance(cmd, EmergencyStop):
        return P.EStopMsg()
    if isinstance(cmd, Home):
        return P.HomeMsg(float(cmd.speed))
    if isinstance(cmd, Tare):
        return P.TareMsg()
    if isinstance(cmd, SetCalibration):
        return P.SetCalibrationMsg(float(cmd.counts_per_newton), float(cmd.zero_counts))
    if isinstance(cmd, SetRate):
        return P.SetRateMsg(int(cmd.force_hz), int(cmd.status_hz))
    if isinstance(cmd, GuardedClose):
        return P.GuardedCloseMsg(mask(cmd.motors), float(cmd.speed), float(cmd.force_n))
    if isinstance(cmd, SetForceLimit):
        return P.SetForceLimitMsg(float(cmd.limit_n))
    if isinstance(cmd, ClearFault):
        return P.ClearFaultMsg()
    raise FingerCommandError(f"command {cmd.name!r} has no wire message")


class _Waiter:
    __slots__ = ("event", "reply", "t_ns")

    def __init__(self) -> None:
        self.event = threading.Event()
        self.reply: P.Message | None = None
        self.t_ns = 0


class SerialFinger(Finger):
    """The finger at the end of a serial link (see the module docstring)."""

    def __init__(self, url: str, clock: Clock, *, baudrate: int = 921600, force_rate_hz: int = 1000,
                 status_rate_hz: int = 100, handshake_timeout_s: float = 1.0,
                 write_timeout_s: float = 0.1, ack_timeout_s: float = 0.05, retries: int = 5,
                 heartbeat_s: float = 0.025, force_limit_n: float | None = None,
                 max_protocol: int = P.PROTOCOL_VERSION) -> None:
        super().__init__()
        if max_protocol not in P.PROTOCOL_VERSIONS:
            raise ValueError(f"max_protocol {max_protocol}: this host speaks {P.PROTOCOL_VERSIONS}")
        self.force_limit_n, self.max_protocol = force_limit_n, max_protocol
        self.protocol = 0  # the session's protocol version, once connected
        self.url, self.clock, self.baudrate = url, clock, baudrate
        self.force_rate_hz, self.status_rate_hz = force_rate_hz, status_rate_hz
        self.handshake_timeout_s, self.write_timeout_s = handshake_timeout_s, write_timeout_s
        self.ack_timeout_s, self.retries, self.heartbeat_s = ack_timeout_s, retries, heartbeat_s
        self.heartbeat_enabled = True  # tests and fault drills switch it off to trip the watchdog
        self.max_speed = math.inf
        self._port: serial.SerialBase | None = None
        self._sink: EventSink | None = None
        self._dec = TypedDecoder()
        self._lock = PortLock(url)
        self._wlock = threading.Lock()  # one writer at a time; guards _seq
        self._cmd_lock = threading.Lock()  # one acknowledged exchange at a time
        self._seq = 0
        self._last_tx_ns = 0  # time.monotonic_ns() of the last frame written
        self._waiters: dict[tuple[str, int], _Waiter] = {}
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lost_lock = threading.Lock()
        self._lost: str | None = None
        self._closed = False
        self._closing = False
        self._rx_seq: int | None = None
        self._us_last: int | None = None
        self._us_base = 0
        self._last_t_ns = 0
        self._c = {"seq_gaps": 0, "frames_missed": 0, "retransmits": 0, "naks": 0, "bytes_in": 0,
                   "bytes_out": 0, "heartbeats": 0, "sink_errors": 0, "faults": 0}

    # -- connecting ---------------------------------------------------------------
    def connect(self, sink: EventSink) -> None:
        """Open, handshake, set the rates, start the threads. Raises
        :class:`FingerConnectError` with what to do about it."""
        if self._port is not None:
            raise FingerConnectError("already connected")
        self._sink = sink
        check_url(self.url)
        try:
            self._lock.acquire()
        except PortInUse as e:
            raise FingerConnectError(str(e)) from e
        except OSError as e:
            raise FingerConnectError(f"{self.url}: cannot take the port's lock {self._lock.path}: "
                                     f"{e.strerror}") from e
        try:
            self._port = self._open()
            self._handshake()
        except BaseException:
            if self._port is not None:
                self._port.close()
            self._port = None
            self._lock.release()
            raise
        for fn, name in ((self._read_loop, "finger-reader"), (self._heartbeat_loop, "finger-heartbeat")):
            t = threading.Thread(target=fn, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        try:
            self.send(SetRate(self.force_rate_hz, self.status_rate_hz))
        except FingerCommandError as e:
            self.close()
            raise FingerConnectError(f"{self.url}: the device refused the sample rate "
                                     f"{self.force_rate_hz} Hz: {e}") from e
        try:
            self._set_force_limit()
        except FingerCommandError as e:
            self.close()
            raise FingerConnectError(f"{self.url}: the device refused the force limit "
                                     f"{self.force_limit_n} N: {e}") from e
        self.info.update(force_rate_hz=self.force_rate_hz, status_rate_hz=self.status_rate_hz)

    def _set_force_limit(self) -> None:
        """Version 2 session set-up: the device's hard force limit."""
        if self.protocol >= 2:
            if self.force_limit_n is not None:
                self.send(SetForceLimit(self.force_limit_n))
            self.info["force_limit_n"] = self.force_limit_n or P.DEFAULT_FORCE_LIMIT_N

    def _open(self) -> serial.SerialBase:
        try:
            port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0.02,
                                         write_timeout=self.write_timeout_s, do_not_open=True)
            if "://" not in self.url:
                port.exclusive = True  # a flock on the device itself, against other programs
            port.open()
        except serial.SerialException as e:
            raise self._open_error(e) from e
        except (OSError, ValueError) as e:
            raise FingerConnectError(f"cannot open {self.url}: {e}") from e
        try:
            port.reset_input_buffer()
        except (serial.SerialException, OSError, NotImplementedError):
            pass
        return port

    def _open_error(self, e: serial.SerialException) -> FingerConnectError:
        code = getattr(e, "errno", None)
        text = str(e)
        if code == errno.ENOENT or "No such file" in text:
            cands = list_ports()
            listing = ("; candidates: " + ", ".join(f"{d} ({desc})" for d, desc in cands)
                       if cands else "; no serial ports found: is the finger plugged in and powered?")
            return FingerConnectError(f"no such port {self.url}{listing} (teapluck-run --list-ports)")
        if code == errno.EACCES or "Permission denied" in text:
            return FingerConnectError(f"permission denied opening {self.url}: {DIALOUT_HINT}")
        if code == errno.EBUSY or "busy" in text.lower() or "exclusively lock" in text:
            return FingerConnectError(f"{self.url} is busy: another program (a serial monitor, "
                                      f"ModemManager) has it open")
        return FingerConnectError(f"cannot open {self.url}: {e}")

    def _handshake(self) -> None:
        port = self._port
        assert port is not None
        deadline = time.monotonic() + self.handshake_timeout_s
        asked = self.max_protocol
        hello = self._frame(P.Hello(asked))
        next_hello = 0.0
        got_bytes = 0
        while time.monotonic() < deadline:
            now = time.monotonic()
            if now >= next_hello:  # the HELLO (or its reply) may be lost on a noisy link
                self._write(hello, connect=True)
                next_hello = now + 0.2
            try:
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError) as e:
                raise FingerConnectError(f"{self.url}: read failed during the handshake: {e}") from e
            got_bytes += len(data)
            self._c["bytes_in"] += len(data)
            for pkt in self._dec.feed(data):
                if isinstance(pkt.msg, P.HelloReply):
                    r = pkt.msg
                    if r.protocol < asked and r.protocol in P.PROTOCOL_VERSIONS:
                        # an older device, which started no session: ask again in its version
                        asked = r.protocol
                        hello, next_hello = self._frame(P.Hello(asked)), 0.0
                        continue
                    return self._accept(r, asked)
        bad_hello = self._dec.malformed_types.get(P.HelloReply.TYPE, 0)
        if bad_hello:
            raise FingerConnectError(
                f"{self.url} answered HELLO with a HELLO_REPLY this host cannot read ({bad_hello} "
                f"malformed, payload too short or too long): the device speaks another protocol "
                f"version than {', '.join(map(str, P.PROTOCOL_VERSIONS))} or its firmware is faulty; "
                f"update one of them")
        if got_bytes == 0:
            raise FingerConnectError(
                f"no answer from {self.url} within {self.handshake_timeout_s:g} s: is the finger "
                f"powered and its firmware running? (a board just plugged in may still be booting)")
        raise FingerConnectError(
            f"{self.url} sent {got_bytes} bytes but no HELLO reply: not a teapluck finger, or the "
            f"wrong baud rate ({self.baudrate}); frames decoded {self._dec.frames}, "
            f"CRC errors {self._dec.crc_errors}")

    def _accept(self, r: P.HelloReply, asked: int) -> None:
        if r.protocol != asked:
            raise FingerConnectError(
                f"{self.url}: the device speaks protocol version {r.protocol}, this host speaks "
                f"{', '.join(map(str, P.PROTOCOL_VERSIONS))}: update the firmware or teapluck so they match")
        check_hello_limits(self.url, r)
        self.protocol = r.protocol
        fw = f"{r.fw_major}.{r.fw_minor}.{r.fw_patch}"
        self.max_speed = float(r.max_speed)
        self.info.update(firmware=r.name, firmware_version=fw, protocol=r.protocol, port=self.url,
                         max_rate_hz=r.max_rate_hz, max_speed=r.max_speed, adc_bits=r.adc_bits)

    # -- commands --------------------------------------------------------------------
    def send(self, cmd: Command) -> None:
        """Send one command and wait for its ACK (retransmitting on loss)."""
        speed = getattr(cmd, "speed", 0.0)
        if abs(speed) > self.max_speed + 1e-9:
            raise FingerCommandError(f"{cmd.name}: speed {speed} steps/s exceeds {self.max_speed:g}")
        msg = command_to_message(cmd)
        if self.protocol and msg.VERSION > self.protocol:  # (not connected: _exchange says so)
            raise FingerCommandError(f"{cmd.name}: needs protocol version {msg.VERSION}; "
                                     f"the session runs version {self.protocol}")
        urgent = isinstance(cmd, EmergencyStop)
        reply = self._exchange(msg, "ack", self.retries, cmd.name, urgent=urgent)
        if isinstance(reply, P.Nak):
            self._c["naks"] += 1
            why = P.ERRORS.get(reply.error, f"error {reply.error}")
            if why == "no_session":  # a device that lost its session mid-run was reset
                self._link_lost("device restarted (it answered no_session)")
            raise FingerCommandError(f"{cmd.name} refused by the device: {why}")

    def rehandshake(self, timeout_s: float = 1.0) -> None:
        """Restart the session on a running link (HELLO, then SET_RATE again).

        The device clears a latched fault (a tripped watchdog) only on a new
        HELLO (protocol, section 4), so a host that recovers from a watchdog
        drill, without closing the port, needs this. Raises
        :class:`FingerCommandError` if no HELLO reply comes."""
        if self._port is None or self._closed:
            raise FingerCommandError("rehandshake: the finger is not connected")
        if self._lost is not None:
            raise FingerCommandError(f"rehandshake: link lost ({self._lost})")
        with self._cmd_lock:
            w = _Waiter()
            self._waiters[("hello", 0)] = w
            try:
                deadline = time.monotonic() + timeout_s
                while not w.event.is_set() and time.monotonic() < deadline:
                    self._write(self._frame(P.Hello(self.protocol)))
                    w.event.wait(min(0.2, max(0.0, deadline - time.monotonic())))
            finally:
                self._waiters.pop(("hello", 0), None)
        if not isinstance(w.reply, P.HelloReply):
            raise FingerCommandError(f"rehandshake: no HELLO reply within {timeout_s:g} s")
        try:
            self._accept(w.reply, self.protocol)
        except FingerConnectError as e:
            raise FingerCommandError(str(e)) from e
        self.send(SetRate(self.force_rate_hz, self.status_rate_hz))
        self._set_force_limit()

    def ping(self, timeout_s: float = 1.0) -> float:
        """Round trip host -> device -> host, seconds (PING/PONG)."""
        t0 = time.perf_counter()
        self._exchange(P.Ping(0), "pong", 0, "ping", timeout_s)
        return time.perf_counter() - t0

    def _exchange(self, msg: P.Message, kind: str, retries: int, what: str,
                  timeout_s: float | None = None, closing: bool = False, urgent: bool = False) -> P.Message:
        """One acknowledged exchange. ``urgent`` (ESTOP) does not wait for the
        exchange in progress: its frame is written at once, between the other
        command's retransmissions."""
        if self._port is None or (self._closed and not closing):
            raise FingerCommandError(f"{what}: the finger is not connected")
        if self._lost is not None:
            raise FingerCommandError(f"{what}: link lost ({self._lost})")
        with contextlib.nullcontext() if urgent else self._cmd_lock:
            with self._wlock:
                seq = self._seq = (self._seq + 1) & 0xFFFF
                frame = P.encode(msg if kind == "ack" else P.Ping(seq), seq, self._host_us())
            w = _Waiter()
            key = (kind, seq)
            self._waiters[key] = w
            try:
                for attempt in range(retries + 1):
                    if attempt:
                        self._c["retransmits"] += 1
                    self._write(frame)
                    if w.event.wait(timeout_s or self.ack_timeout_s) and w.reply is not None:
                        return w.reply
                    # woken without a reply: the link was lost under us
                    if self._lost is not None:
                        raise FingerCommandError(f"{what}: link lost ({self._lost})")
            finally:
                self._waiters.pop(key, None)
        raise FingerCommandError(f"{what}: no answer from the device after {retries + 1} tries")

    def _frame(self, msg: P.Message) -> bytes:
        with self._wlock:
            return self._frame_locked(msg)

    def _frame_locked(self, msg: P.Message) -> bytes:
        self._seq = (self._seq + 1) & 0xFFFF
        return P.encode(msg, self._seq, self._host_us())

    def _host_us(self) -> int:
        return self.clock.now_ns() // 1000

    def _write(self, frame: bytes, connect: bool = False) -> None:
        port = self._port
        if port is None:
            raise FingerCommandError("the finger is not connected")
        try:
            with self._wlock:
                self._put_locked(port, frame)
        except serial.SerialTimeoutException as e:
            if connect:
                raise FingerConnectError(f"{self.url}: write timed out during the handshake") from e
            raise FingerCommandError(f"write to {self.url} timed out after {self.write_timeout_s} s") from e
        except (serial.SerialException, OSError) as e:
            if connect:
                raise FingerConnectError(f"{self.url}: write failed during the handshake: {e}") from e
            self._link_lost(f"write failed: {e}")
            raise FingerCommandError(f"write to {self.url} failed: {e}") from e

    def _put_locked(self, port: serial.SerialBase, frame: bytes) -> None:
        port.write(frame)
        self._last_tx_ns = time.monotonic_ns()
        self._c["bytes_out"] += len(frame)

    # -- threads --------------------------------------------------------------------------
    def _heartbeat_loop(self) -> None:
        period_ns = int(self.heartbeat_s * 1e9)
        wait = self.heartbeat_s
        while not self._stop.wait(wait):
            quiet_ns = time.monotonic_ns() - self._last_tx_ns
            if quiet_ns < period_ns:  # something else was written meanwhile: wait out the rest
                wait = max(0.001, (period_ns - quiet_ns) / 1e9)
                continue
            wait = self.heartbeat_s
            if not self.heartbeat_enabled:
                continue
            try:
                self._write(self._frame(P.Heartbeat()))
                self._c["heartbeats"] += 1
            except FingerCommandError:
                if self._lost is not None or self._stop.is_set():
                    return

    def _reader_heartbeat(self) -> None:
        """From the reader: a HEARTBEAT if the link has been quiet for
        ``heartbeat_s``. Never blocks on another writer -- one that holds the
        write lock is writing, so the link is not quiet."""
        if (not self.heartbeat_enabled
                or time.monotonic_ns() - self._last_tx_ns < self.heartbeat_s * 1e9
                or not self._wlock.acquire(blocking=False)):
            return
        try:
            port = self._port
            if port is None:
                return
            self._put_locked(port, self._frame_locked(P.Heartbeat()))
            self._c["heartbeats"] += 1
        except (serial.SerialException, OSError):
            pass  # the heartbeat thread's next write, or the read, reports the link
        finally:
            self._wlock.release()

    def _read_loop(self) -> None:
        port = self._port
        assert port is not None
        while not self._stop.is_set():
            try:
                data = port.read(max(1, port.in_waiting))
            except Exception as e:  # SerialException, OSError, a port closed under us
                if not self._closing:
                    self._link_lost(f"read failed: {e}")
                return
            if not data:
                continue
            self._c["bytes_in"] += len(data)
            for pkt in self._dec.feed(data):
                try:
                    self._handle(pkt)
                except Exception:  # a sink that raised: count it, keep reading
                    self._c["sink_errors"] += 1
            self._reader_heartbeat()

    def _handle(self, pkt: P.Packet) -> None:
        if self._restarted(pkt):
            return
        if self._rx_seq is not None:
            missed = (pkt.seq - self._rx_seq - 1) & 0xFFFF
            if missed:
                self._c["seq_gaps"] += 1
                self._c["frames_missed"] += missed
        self._rx_seq = pkt.seq
        msg = pkt.msg
        if isinstance(msg, (P.Ack, P.Nak)):
            self._wake(("ack", msg.acked_seq), msg)
            return
        if isinstance(msg, P.Pong):
            self._wake(("pong", msg.token), msg)
            return
        if isinstance(msg, P.HelloReply):  # only after rehandshake(): the session restarted
            self._wake(("hello", 0), msg)
            return
        sink = self._sink
        if sink is None:
            return
        now = self.clock.now_ns()
        dev_us = self._unwrap(pkt.time_us)
        if isinstance(msg, P.Force):
            n = len(msg.samples)
            period_ns = msg.period_us * 1000
            for i, (raw, newtons) in enumerate(msg.samples):
                t = max(self._last_t_ns, now - (n - 1 - i) * period_ns)
                self._last_t_ns = t
                sink(ForceSample(t, dev_us + i * msg.period_us, int(raw), round(newtons, 6)))
        elif isinstance(msg, P.Status):
            self._last_t_ns = max(self._last_t_ns, now)
            sink(MotorStatus(self._last_t_ns, dev_us, tuple(  # type: ignore[arg-type]
                MotorState(pos, bool(f & P.MOVING), bool(f & P.STALLED), bool(f & P.LIMIT))
                for pos, f in msg.motors)))
        elif isinstance(msg, P.Fault):
            self._c["faults"] += 1
            self._last_t_ns = max(self._last_t_ns, now)
            sink(DeviceFault(self._last_t_ns, DEVICE_FAULTS.get(msg.code, f"fault_{msg.code}"), msg.message))
        elif isinstance(msg, P.GuardDone):
            self._last_t_ns = max(self._last_t_ns, now)
            sink(GuardDone(self._last_t_ns, dev_us, P.GUARD_REASONS.get(msg.reason, f"reason_{msg.reason}"),
                           int(msg.raw), round(msg.newtons, 6)))

    def _wake(self, key: tuple[str, int], msg: P.Message) -> None:
        w = self._waiters.get(key)
        if w is not None and not w.event.is_set():
            w.reply = msg
            w.event.set()

    def _restarted(self, pkt: P.Packet) -> bool:
        """A device clock that jumps back (not a 32-bit wrap) is a device that
        was reset under a running session: say so, once, as a lost link --
        not as millions of missed frames."""
        last = self._us_last
        if last is None or pkt.time_us >= last - RESTART_BACK_US or pkt.time_us < last - (1 << 31):
            return False
        self._link_lost(f"device restarted (its clock went back from {last / 1e6:.3f} s "
                        f"to {pkt.time_us / 1e6:.3f} s)")
        self._rx_seq, self._us_last = None, None  # its counters start again too
        return True

    def _unwrap(self, t_us: int) -> int:
        """Device µs is 32 bits (wraps after 71.6 min): make it monotonic."""
        if self._us_last is not None and t_us < self._us_last - (1 << 31):
            self._us_base += 1 << 32
        self._us_last = t_us
        return self._us_base + t_us

    def _link_lost(self, reason: str) -> None:
        with self._lost_lock:
            if self._lost is not None or self._closing:
                return
            self._lost = reason
        for w in list(self._waiters.values()):
            w.event.set()
        sink = self._sink
        if sink is not None:
            try:
                sink(LinkLost(self.clock.now_ns(), f"{self.url}: {reason}"))
            except Exception:
                self._c["sink_errors"] += 1

    # -- closing ------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the motors and open the grippers (e-stop), stop the threads,
        close the port. Idempotent; safe after a lost link."""
        if self._closed:
            return
        self._closed = True
        if self._port is not None and self._lost is None and self._threads:
            try:
                self._closing = True
                self._exchange(P.EStopMsg(), "ack", 2, "estop", closing=True, urgent=True)
            except FingerCommandError:
                pass  # the link is gone: the device's watchdog makes it safe
        self._closing = True
        self._stop.set()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        if self._port is not None:
            try:
                self._port.close()
            except Exception:  # closing a dead port must not mask the original problem
                pass
        self._lock.release()

    def counters(self) -> dict[str, int]:
        d = self._dec
        return {"frames": d.frames, "crc_errors": d.crc_errors, "malformed": d.malformed,
                "bytes_dropped": d.bytes_dropped, **self._c}

    @property
    def link_lost(self) -> str | None:
        """Why the link was lost, or None."""
        return self._lost
