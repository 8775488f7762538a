"""Fault -> ESTOP bytes written, on the real machine and driver.

The plucking machine (``Plucker`` on a ``Core``) drives the real
``SerialFinger`` over a pseudo-terminal to the firmware emulator. The clamp
starts (both MOVE_TOs acknowledged), then the device falls silent (every
device frame dropped) and the clamp's deadline passes: the machine enters
``fault_timeout``. Measured: from the dispatch of that timeout to the moment
the ESTOP frame is handed to the port.

Baseline, in the same run, interleaved: the machine with the order it had
before (the phase's exit STOP first, the e-stop on entering the fault), so
the ESTOP waits out the STOP's retransmissions.

    python benchmarks/estop_latency.py [--n 10]
"""
from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from teapluck.drivers.emulator import Emulator, LinkFaults
from teapluck.drivers.positioner import Positioner
from teapluck.drivers.serial_finger import SerialFinger
from teapluck.runtime.config import Config
from teapluck.runtime.core import Core, QueueSource
from teapluck.runtime.machine import Plucker
from teapluck.runtime.recorder import NullRecorder
from teapluck.vocab.clock import MonotonicClock
from teapluck.vocab.commands import EmergencyStop
from teapluck.vocab.events import Detections, PositionerArrived, Start, Timeout
from teapluck.vocab.targets import Target

ESTOP_TYPE = 0x14


class _Still(Positioner):
    def move_to(self, x_mm: float, y_mm: float, t_ns: int) -> None:
        pass


class _OldOrder(Plucker):
    """The order before: no e-stop in the transition; the phase's exit STOP,
    then the e-stop on entering the fault."""

    def _safe_first(self, event: Any) -> None:
        pass

    def on_enter_fault(self, event: Any) -> None:
        self.core.command(EmergencyStop())


def one(machine_cls: type[Plucker], seed: int) -> tuple[float, float]:
    """(wall ms, CPU ms of the dispatching thread) from the fault's dispatch
    to the ESTOP frame's write."""
    cfg = Config()
    cfg.control.verify_with_camera = False
    cfg.control.tare_when_idle = False
    with Emulator(seed=seed) as emu:
        clock = MonotonicClock()
        src = QueueSource(clock)
        finger = SerialFinger(emu.port, clock)
        finger.connect(src.put)  # a loaded machine may need the whole handshake second
        written: list[tuple[int, int]] = []
        port = finger._port
        real_write = port.write

        def write(data: bytes) -> int:
            if b"\x03\x14" in data[:3]:  # COBS code byte, then the ESTOP type
                written.append((time.monotonic_ns(), time.thread_time_ns()))
            return real_write(data)

        port.write = write
        try:
            core = Core(src, finger, _Still(), NullRecorder())
            m = machine_cls(core, cfg)
            t = clock.now_ns()
            core.dispatch(Start(t))
            tgt = Target((100, 100, 20, 20), 400, (110.0, 110.0), (110.0, 120.0), 0.9)
            core.dispatch(Detections(t + 1, 0, t + 1, (tgt,)))
            core.dispatch(PositionerArrived(t + 2, 27.5, 30.0))
            assert m.state == "cycle_clamp", m.state
            emu.faults = LinkFaults(drop_rate=1.0)  # the device falls silent
            c0, t0 = time.thread_time_ns(), time.monotonic_ns()
            core.dispatch(Timeout(core.deadlines["clamp"], "clamp"))
            assert m.state.startswith("fault"), m.state
            if not written:
                return float("nan"), float("nan")
            return (written[0][0] - t0) / 1e6, (written[0][1] - c0) / 1e6
        finally:
            finger.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10, help="faults of each kind (interleaved)")
    args = ap.parse_args()
    new, old = [], []
    for i in range(args.n):
        new.append(one(Plucker, i))
        old.append(one(_OldOrder, i))
    a, b = np.array(new), np.array(old)
    for name, x in (("e-stop first", a), ("STOP first (before)", b)):
        print(f"fault -> ESTOP written, {name:<20} n={len(x)}  wall median {np.median(x[:, 0]):.3f} ms "
              f"(max {x[:, 0].max():.3f}), CPU of the core thread median {np.median(x[:, 1]):.3f} ms")
    print(f"ratio of wall medians: {np.median(b[:, 0]) / np.median(a[:, 0]):.0f}x; load average "
          f"{open('/proc/loadavg').read().split()[0]}")


if __name__ == "__main__":
    main()
