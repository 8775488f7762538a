"""The host against a hostile finger on a pty (``tests/hostile_device.py``,
its own codec): e-stop first and fast, non-finite force, a device that never
homes, a reset mid-run, bad handshakes, a second host on the same port.

Every wait is bounded by a timeout; nothing sleeps for correctness."""
from __future__ import annotations

import math
import os
import threading
import time

import pytest
from hostile_device import ESTOP, HEARTBEAT, Behaviour, HostileDevice, WriteLog
from simhelpers import small_config

from teapluck.drivers.finger import FingerConnectError
from teapluck.drivers.serial_finger import SerialFinger
from teapluck.replays.check import check_log
from teapluck.replays.logs import LogReader
from teapluck.runtime import cli
from teapluck.runtime.live import run_live
from teapluck.runtime.recorder import Recorder
from teapluck.vocab.clock import MonotonicClock


def _config(dev: HostileDevice, **sections):
    # real time on a shared 2-core machine: a scheduling hiccup must not fault these runs
    # (and an answer may take longer than the default 50 ms)
    c = small_config(run={"plucks": 1}, **{"timeouts": {"sensor_stale_ms": 1000.0},
                                           "finger": {"ack_timeout_ms": 200.0}, **sections})
    c.finger.port = dev.port
    return c


def _run(tmp_path, dev: HostileDevice, limit_s: float = 60.0, **sections):
    """A live run against the device; stopped by the operator after ``limit_s``
    (a run that should have ended on its own and did not fails its asserts)."""
    stop = threading.Event()
    done = threading.Event()

    def guard() -> None:
        if not done.wait(limit_s):
            stop.set()

    threading.Thread(target=guard, daemon=True).start()
    log = tmp_path / "hostile.mcap"
    try:
        res, code = run_live(_config(dev, **sections), log, install_signals=False, stop_event=stop,
                             status_period_s=0.02)
    finally:
        done.set()
    return log, res, code


class _FaultClock(Recorder):
    """A recorder in front of the real one that notes when the first
    transition into a fault was recorded (time.monotonic_ns())."""

    def __init__(self, inner: Recorder) -> None:
        self.inner = inner
        self.fault_ns: int | None = None
        self.fault: dict | None = None
        self.fault_cpu_ns = self.thread = 0
        self.state = ""  # the state the machine was in when the fault came

    def input(self, seq, ev):
        self.inner.input(seq, ev)

    def output(self, kind, data):
        if kind == "transition" and self.fault_ns is None and data["dest"].startswith("fault"):
            self.fault_ns, self.fault = time.monotonic_ns(), data
            self.fault_cpu_ns, self.thread = time.thread_time_ns(), threading.get_ident()
        elif kind == "transition" and self.fault_ns is None:
            self.state = data["dest"]
        self.inner.output(kind, data)

    def frame(self, *a):
        self.inner.frame(*a)

    def summary(self, data):
        self.inner.summary(data)

    def close(self):
        self.inner.close()


def test_estop_is_written_first_and_within_5_ms_of_the_fault(tmp_path):
    """The device falls silent as the slow close begins: the stale sensor
    faults, and the ESTOP frame is the first command written after it -- not
    behind the retries of the clamp's STOP.

    5 ms is asserted on the core thread's own time (CPU), which a loaded test
    machine's scheduler cannot stretch; on the wall clock, only that nothing
    waited for an answer on the way (less than one ack timeout). The wall
    figure on a quiet host is benchmarks/estop_latency.py's."""
    clock = MonotonicClock()
    writes = WriteLog()
    timer: list[_FaultClock] = []
    with HostileDevice(Behaviour(quiet_after="velocity")) as dev:
        cfg = _config(dev)
        finger = SerialFinger(dev.port, clock, **cfg.finger.serial_options())
        real_open = finger._open

        def open_and_wrap():
            port = real_open()
            writes.wrap_port(port)
            return port

        finger._open = open_and_wrap
        res, code = run_live(cfg, tmp_path / "e.mcap", finger=finger, clock=clock, install_signals=False,
                             recorder_wrap=lambda r: timer.append(_FaultClock(r)) or timer[0])
    t = timer[0]
    assert code == 1 and t.fault_ns is not None, res.exit_reason
    # the clamp was closing (its STOP was due) -- unless a scheduling hiccup of
    # the loaded test machine made the sensor stale earlier: ESTOP first either way
    assert t.state in ("cycle_clamp", "cycle_approach", "cycle_detect"), t.fault
    after = [f for f in writes.frames if f[0] >= t.fault_ns and f[3] != HEARTBEAT]
    assert after and after[0][3] == ESTOP, [hex(f[3]) for f in after[:8]]
    wall_ns, cpu_ns, thread, _ = after[0]
    assert thread == t.thread  # written by the core itself, in the step that entered the fault
    cpu_ms = (cpu_ns - t.fault_cpu_ns) / 1e6
    assert cpu_ms <= 5.0, f"fault -> ESTOP bytes written took {cpu_ms:.2f} ms of the core's time"
    wall_ms = (wall_ns - t.fault_ns) / 1e6
    assert wall_ms < cfg.finger.ack_timeout_ms, f"fault -> ESTOP bytes written: {wall_ms:.1f} ms wall"


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_force_is_a_device_fault_logged_and_replayed(tmp_path, capsys, value):
    with HostileDevice(Behaviour(nan_after=400, nan_value=value, junk_every=97)) as dev:
        log = tmp_path / "nan.mcap"
        code = cli.main(["--port", dev.port, "--log", str(log), "--plucks", "1",
                         "--set", "timeouts.sensor_stale_ms=1000.0", "--set", "finger.ack_timeout_ms=200.0",
                         "--set", "camera.width=320",
                         "--set", "camera.height=240", "--set", "camera.fps=5.0"])
    out, err = capsys.readouterr()
    assert code == 1, err
    assert "Traceback" not in err and "Table 5" in out
    assert "non-finite force" in out and ("nan" in out if value != value else "inf" in out)
    reader = LogReader(log)
    msgs = list(reader.messages())
    assert reader.complete and not reader.problems
    text = "nan" if value != value else "inf"
    bad = [m.data for m in msgs if m.topic == "/finger/force" and m.data["newtons"] == text]
    assert bad, "the non-finite samples were not logged as received"
    trans = [m.data for m in msgs if m.topic == "/machine/transition"]
    assert trans[-1]["dest"] == "fault_device"
    r = check_log(log)
    assert r.ok, r.divergence and r.divergence.describe()


def test_a_device_that_never_homes_halts_after_bounded_recovery(tmp_path):
    with HostileDevice(Behaviour(never_home=True)) as dev:
        log, res, code = _run(tmp_path, dev, timeouts={"sensor_stale_ms": 1000.0, "clamp_s": 0.4,
                                                       "reset_s": 0.4})
    assert code == 1 and res.faulted, res.exit_reason
    assert "without the finger homing" in res.exit_reason
    trans = [m.data for m in LogReader(log).messages() if m.topic == "/machine/transition"]
    assert sum(t["dest"] == "fault_timeout" for t in trans) == 3
    assert check_log(log).ok


def test_a_device_reset_mid_run_is_reported_as_a_restart(tmp_path):
    with HostileDevice(Behaviour(reset_after=600)) as dev:
        log, res, code = _run(tmp_path, dev)
    assert code == 1 and "device restarted" in res.exit_reason, res.exit_reason
    assert res.counters["frames_missed"] < 1000
    assert check_log(log).ok


@pytest.mark.parametrize("behaviour,want,not_want", [
    (Behaviour(silent=True), "no answer from", None),
    (Behaviour(junk_flood=True), "no HELLO reply", None),
    (Behaviour(protocol=3), "speaks protocol version 3", None),
    (Behaviour(short_hello=True), "HELLO_REPLY this host cannot read", "baud"),
    (Behaviour(max_speed=0), "max_speed 0", None),
    (Behaviour(adc_bits=0), "adc_bits 0", None),
])
def test_bad_handshakes_are_refused_with_the_reason(behaviour, want, not_want):
    with HostileDevice(behaviour) as dev:
        f = SerialFinger(dev.port, MonotonicClock(), handshake_timeout_s=0.6)
        with pytest.raises(FingerConnectError) as e:
            f.connect(lambda ev: None)
        f.close()
    assert want in str(e.value)
    if not_want:
        assert not_want not in str(e.value)


def test_a_second_host_on_the_port_is_refused_with_the_owner_pid(tmp_path, capsys):
    with HostileDevice() as dev:
        first = SerialFinger(dev.port, MonotonicClock())
        first.connect(lambda ev: None)
        try:
            second = SerialFinger(dev.port, MonotonicClock())
            with pytest.raises(FingerConnectError, match=f"in use by PID {os.getpid()}"):
                second.connect(lambda ev: None)
            code = cli.main(["--port", dev.port, "--no-log", "--quiet"])
            err = capsys.readouterr().err
            assert code == 2 and f"in use by PID {os.getpid()}" in err
            assert len(err.strip().splitlines()) == 1
        finally:
            first.close()
        again = SerialFinger(dev.port, MonotonicClock())  # the lock went with the first host
        again.connect(lambda ev: None)
        again.close()


@pytest.mark.parametrize("url", ["socket://localhost:99999", "socket://localhost:0", "socket://localhost:x",
                                 "socket://[::1:7000", "rfc2217://localhost"])
def test_an_impossible_tcp_port_is_one_clear_line(capsys, url):
    assert cli.main(["--port", url, "--no-log"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "TCP port must be a number within 1..65535" in err[0]
