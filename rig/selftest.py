"""The hardware self-test (``teapluck-rig selftest``): is this finger fit to run?

Checks, in order, each a row of the pass/fail table:

1. **handshake**: the device answers HELLO, speaks our protocol; its firmware
   name and version.
2. **force noise**: with the jaws open and nothing on the gauge, the spread
   (1 sigma) of the calibrated force over the window is below a floor, and the
   sensor is alive throughout (a stuck ADC repeats one value; a live one never
   repeats one for ``stuck_ms``, so a sensor that sticks part-way fails too).
3. **force drift**: the slope of a line through the window, times its length.
4. **sample rate**: samples per second of *device* time against the rate set,
   and gaps in the device timestamps (lost frames); link counters.
5. **motor <name>** (x3): the motor moves a small distance out and back and
   its STATUS reports the position it was sent to, without a stall flag.
6. **watchdog**: with heartbeats switched off the device raises FAULT
   ``watchdog`` (protocol, section 4); a new HELLO clears the latch and
   motion works again.
7. **e-stop**: during a slow move, ESTOP stops the motor before its target
   and opens the pair.

Why on the real link: every check goes through the same driver, pty or USB,
as a run, and everything (inputs, commands, the results) is logged to MCAP
like a run, so a failed self-test can be read afterwards.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from teapluck.drivers.finger import FingerError
from teapluck.rig.link import Link, RigError, RigSink, SoftLimits, firmware_line, open_link
from teapluck.runtime.recorder import McapRecorder, Recorder
from teapluck.runtime.run import run_metadata
from teapluck.vocab.clock import MonotonicClock
from teapluck.vocab.commands import EmergencyStop, Home, MoveTo
from teapluck.vocab.events import MOTORS

if TYPE_CHECKING:
    from teapluck.runtime.config import Config


@dataclass
class Check:
    name: str
    ok: bool
    value: str
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "ok": self.ok, "value": self.value, "detail": self.detail}


@dataclass(frozen=True)
class SelftestLimits:
    """Pass/fail thresholds (defaults fit the paper's 3..4 N clamp window:
    10 mN of noise is 0.3 % of the set point)."""

    noise_max_n: float = 0.05
    drift_max_n: float = 0.05  # over the window
    rate_tolerance: float = 0.02  # fraction of the set rate
    max_gap_samples: int = 0  # missing samples allowed (device timestamps)
    stuck_ms: float = 50.0  # one raw value held this long is a stuck sensor (the runtime's default)
    move_mm: float = 1.0
    move_mm_s: float = 5.0
    position_tolerance_steps: int = 2
    move_timeout_s: float = 3.0
    watchdog_timeout_s: float = 2.0
    estop_mm_s: float = 0.5


@dataclass
class SelftestResult:
    checks: list[Check] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return bool(self.checks) and all(c.ok for c in self.checks)

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "checks": [c.to_dict() for c in self.checks], "firmware": self.info}


def run_selftest(link: Link, *, seconds: float = 10.0, limits: SelftestLimits = SelftestLimits(),
                 soft: SoftLimits, force_rate_hz: int = 1000,
                 on_check: Callable[[Check], None] | None = None) -> SelftestResult:
    """Run every check (a failed one does not stop the others, except a
    lost link); ``on_check`` sees each row as it is decided."""
    res = SelftestResult(info=dict(link.finger.info))

    def add(c: Check) -> None:
        res.checks.append(c)
        if not c.ok:
            link.sink.record_error(link.clock.now_ns(), "selftest", f"{c.name}: FAIL {c.value}: {c.detail}")
        if on_check is not None:
            on_check(c)

    add(Check("handshake", True, firmware_line(link.finger.info), f"port {link.finger.info.get('port', '?')}"))
    steps: list[tuple[str, Callable[[], list[Check]]]] = [
        ("force", lambda: _force_checks(link, seconds, limits, force_rate_hz))]
    steps += [(f"motor {m}", lambda m=m: [_motor_check(link, m, limits, soft)]) for m in MOTORS]
    steps += [("watchdog", lambda: [_watchdog_check(link, limits, soft)]),
              ("e-stop", lambda: [_estop_check(link, limits, soft)])]
    for name, step in steps:
        if link.sink.lost is not None:
            add(Check("link", False, "lost", link.sink.lost.reason))
            break
        try:
            for c in step():
                add(c)
        except (RigError, FingerError) as e:
            add(Check(name, False, "error", str(e)))
    return res


def _force_checks(link: Link, seconds: float, lim: SelftestLimits, rate_hz: int) -> list[Check]:
    n = max(10, int(seconds * rate_hz))
    got = link.collect(n, timeout_s=seconds * 3 + 5)
    raw = np.array([s.raw for s in got], dtype=float)
    newt = np.array([s.newtons for s in got], dtype=float)
    dev_us = np.array([s.device_us for s in got], dtype=np.int64)
    t = (dev_us - dev_us[0]) / 1e6
    span = float(t[-1]) if len(t) > 1 else 0.0
    slope, icpt = np.polyfit(t, newt, 1) if span > 0 else (0.0, float(newt.mean()))
    noise = float(np.std(newt - (slope * t + icpt), ddof=1))
    drift = float(slope * span)
    distinct = len(np.unique(raw))
    start, run = longest_repeat(raw)
    out: list[Check] = []
    if run * 1000.0 / rate_hz >= lim.stuck_ms and run >= 10:
        where = "all" if run == len(raw) else f"from {t[start]:.2f} s on, {run} of {len(raw)}"
        out.append(Check("force noise", False, f"{noise * 1000:.2f} mN",
                         f"sensor stuck: {where} samples read {int(raw[start])} counts (a live ADC "
                         f"never holds one value for {lim.stuck_ms:g} ms): check the bridge wiring "
                         f"and the amplifier"))
    else:
        ok = noise <= lim.noise_max_n
        out.append(Check("force noise", ok, f"{noise * 1000:.2f} mN (1 sigma)",
                         f"limit {lim.noise_max_n * 1000:g} mN; raw {raw.std(ddof=1):.2f} counts, "
                         f"{distinct} distinct values"
                         + ("" if ok else ": shield the bridge cable, check the amplifier's supply")))
    ok = abs(drift) <= lim.drift_max_n
    out.append(Check("force drift", ok, f"{drift * 1000:+.2f} mN over {span:.1f} s",
                     f"limit {lim.drift_max_n * 1000:g} mN; mean {newt.mean():+.4f} N"
                     + ("" if ok else ": let the bridge warm up, re-tare, recalibrate")))
    period_us = 1e6 / rate_hz
    rate = (len(got) - 1) / span if span > 0 else 0.0
    diffs = np.diff(dev_us)
    missing = int(np.sum(np.maximum(0, np.round(diffs / period_us) - 1)))
    c = link.finger.counters()
    ok = abs(rate - rate_hz) <= lim.rate_tolerance * rate_hz and missing <= lim.max_gap_samples
    out.append(Check("sample rate", ok, f"{rate:.1f} Hz (set {rate_hz})",
                     f"{missing} samples missing in {len(got)}, max gap {diffs.max() / 1000:.2f} ms; link: "
                     f"seq gaps {c.get('seq_gaps', 0)}, crc errors {c.get('crc_errors', 0)}, "
                     f"retransmits {c.get('retransmits', 0)}"))
    return out


def longest_repeat(values: np.ndarray) -> tuple[int, int]:
    """(start, length) of the longest run of one repeated value."""
    if len(values) == 0:
        return 0, 0
    change = np.flatnonzero(np.diff(values) != 0) + 1
    starts = np.concatenate(([0], change))
    lengths = np.diff(np.concatenate((starts, [len(values)])))
    i = int(np.argmax(lengths))
    return int(starts[i]), int(lengths[i])


def wait_position(sink: RigSink, motor: str, target: int, tol: int, timeout: float) -> bool:
    """Wait until STATUS has ``motor`` within ``tol`` of ``target`` and not moving."""
    i = MOTORS.index(motor)

    def there(s: RigSink) -> bool:
        st = s.status
        return st is not None and abs(st.motors[i].position - target) <= tol and not st.motors[i].moving
    return sink.wait_for(there, timeout)


def wait_fresh_status(sink: RigSink, timeout: float = 1.0) -> None:
    """Wait for a STATUS newer than now (the one in hand may predate a command)."""
    with sink.cond:
        n = sink.n_status
    if not sink.wait_for(lambda s: s.n_status >= n + 2, timeout):
        raise RigError("no motor STATUS from the device: is it streaming?")


def _motor_check(link: Link, motor: str, lim: SelftestLimits, soft: SoftLimits) -> Check:
    sink, spm = link.sink, soft.steps_per_mm
    wait_fresh_status(sink)
    i = MOTORS.index(motor)
    pos = sink.positions()
    assert pos is not None
    start = pos[i]
    lo, hi = soft.range(motor, pos)
    d = int(round(lim.move_mm * spm))
    target = start + d if start + d <= hi else start - d
    soft.check(motor, target, pos)
    speed = lim.move_mm_s * spm
    link.send(MoveTo(motor, target, speed))
    out_ok = wait_position(sink, motor, target, lim.position_tolerance_steps, lim.move_timeout_s)
    reached = sink.status.motors[i] if sink.status else None
    link.send(MoveTo(motor, start, speed))
    back_ok = out_ok and wait_position(sink, motor, start, lim.position_tolerance_steps, lim.move_timeout_s)
    now = sink.status.motors[i] if sink.status else None
    if out_ok and back_ok:
        return Check(f"motor {motor}", True, f"{start}->{target}->{now.position if now else '?'} steps",
                     f"{lim.move_mm:g} mm out and back at {lim.move_mm_s:g} mm/s")
    flags = []
    if reached is not None and reached.stalled:
        flags.append("stalled flag set")
    if reached is not None and reached.limit:
        flags.append("at a hard limit")
    where = reached.position if reached is not None else "?"
    leg = "out" if not out_ok else "back"
    return Check(f"motor {motor}", False, f"sent {target if leg == 'out' else start}, at {where} steps",
                 f"did not reach the position on the way {leg} within {lim.move_timeout_s:g} s"
                 + (f" ({', '.join(flags)})" if flags else "")
                 + ": check the driver's enable and current, the motor cable, the coupling")


def _watchdog_check(link: Link, lim: SelftestLimits, soft: SoftLimits) -> Check:
    sink, finger = link.sink, link.finger
    rehello = getattr(finger, "rehandshake", None)
    if rehello is None or not hasattr(finger, "heartbeat_enabled"):
        return Check("watchdog", False, "not testable", "the driver cannot stop its heartbeats")
    with sink.cond:
        n_faults = len(sink.faults)
    t0 = time.monotonic()
    finger.heartbeat_enabled = False
    try:
        fired = sink.wait_for(lambda s: any(f.code == "watchdog" for f in s.faults[n_faults:]),
                              lim.watchdog_timeout_s)
        took = time.monotonic() - t0
    finally:
        finger.heartbeat_enabled = True
    if not fired:
        return Check("watchdog", False, "did not fire",
                     f"no FAULT watchdog {lim.watchdog_timeout_s:g} s after the heartbeats stopped: "
                     f"the device would not make itself safe if the host hung; update the firmware")
    latched = False
    try:
        link.send(Home(lim.move_mm_s * soft.steps_per_mm))
    except FingerError as e:
        latched = "fault_latched" in str(e) or "latched" in str(e)
    rehello()
    recovered = True
    try:
        link.send(Home(lim.move_mm_s * soft.steps_per_mm))
    except FingerError:
        recovered = False
    ok = latched and recovered
    detail = (f"fired {took * 1000:.0f} ms after the heartbeats stopped (device limit 250 ms); "
              f"motion {'refused' if latched else 'NOT refused'} while latched; "
              f"{'cleared' if recovered else 'NOT cleared'} by a new HELLO")
    return Check("watchdog", ok, f"{took * 1000:.0f} ms", detail)


def _estop_check(link: Link, lim: SelftestLimits, soft: SoftLimits) -> Check:
    sink, spm = link.sink, soft.steps_per_mm
    motor = "b_switch"
    i = MOTORS.index(motor)
    wait_fresh_status(sink)
    pos = sink.positions()
    assert pos is not None
    start = pos[i]
    target = min(start + int(round(lim.move_mm * spm)), soft.range(motor, pos)[1])
    speed = lim.estop_mm_s * spm  # slow: the stop must land well before the target
    link.send(MoveTo(motor, target, speed))
    moving = sink.wait_for(lambda s: s.status is not None and s.status.motors[i].position >= start + 5, 2.0)
    if not moving:
        link.send(EmergencyStop())
        return Check("e-stop", False, "not testable", f"{motor} did not start moving (see its motor row)")
    link.send(EmergencyStop())
    # ESTOP: stop at once, then open the pair (B-switch back to 0); the motor
    # must never get to its target on the way
    seen = [start]

    def opened(s: RigSink) -> bool:
        st = s.status
        if st is None:
            return False
        seen.append(st.motors[i].position)
        return abs(st.motors[i].position) <= lim.position_tolerance_steps and not st.motors[i].moving
    is_open = sink.wait_for(opened, lim.move_timeout_s)
    peak = max(seen)
    ok = is_open and peak < target - lim.position_tolerance_steps
    how = (f"stopped at {peak} steps of {target}, then opened" if ok else
           f"peak {peak} of {target} steps, {'open' if is_open else 'NOT open'}: the motor ran on "
           f"or did not open after ESTOP: check the firmware's ESTOP handling")
    return Check("e-stop", ok, f"stop at {peak}/{target} steps", f"{motor} at {lim.estop_mm_s:g} mm/s: {how}")


def format_table(res: SelftestResult) -> str:
    w = max(len(c.name) for c in res.checks) if res.checks else 8
    rows = [f"{'check':<{w}}  result  {'value':<30} detail"]
    for c in res.checks:
        rows.append(f"{c.name:<{w}}  {'PASS' if c.ok else 'FAIL':<6}  {c.value:<30} {c.detail}")
    n_fail = sum(not c.ok for c in res.checks)
    rows.append("")
    rows.append("self-test PASSED" if res.ok else f"self-test FAILED ({n_fail} of {len(res.checks)} checks)")
    return "\n".join(rows)


def selftest_port(port: str, cfg: "Config", *, log: Path | None = None, seconds: float = 10.0,
                  limits: SelftestLimits = SelftestLimits(),
                  on_check: Callable[[Check], None] | None = None) -> SelftestResult:
    """Connect, run the self-test, log it to MCAP (``log``), leave the finger
    safe (ESTOP on close). Raises FingerConnectError when it cannot connect,
    RecorderError when the log cannot be written."""
    clock = MonotonicClock()
    recorder: Recorder | None = None
    if log is not None:
        recorder = McapRecorder(log, run_metadata(cfg, "selftest", {"epoch_ns": clock.epoch_ns,
                                                                   "calibration": cfg.to_dict()["calibration"]}))
    link = None
    try:
        link = open_link(port, cfg, recorder=recorder, clock=clock)
        res = run_selftest(link, seconds=seconds, limits=limits, soft=SoftLimits.from_config(cfg),
                           force_rate_hz=cfg.finger.force_rate_hz, on_check=on_check)
        try:  # leave it homed: the next command (a run) starts from home
            link.send(Home(cfg.control.home_mm_s * cfg.control.steps_per_mm))
        except FingerError:
            pass
        if recorder is not None:
            recorder.summary({"attempts": 0, "counts": {}, "success_rate": 0.0, "t_ns": clock.now_ns(),
                              "exit_reason": "selftest " + ("passed" if res.ok else "failed"),
                              "selftest": res.to_dict(), "counters": link.finger.counters()})
        return res
    finally:
        if link is not None:
            link.finger.close()
        if recorder is not None:
            recorder.close()
