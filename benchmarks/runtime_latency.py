"""Host latency on the force path, over the emulator's pseudo-terminal.

Two figures, p50 / p99 / max:

* arrival -> dispatch: from a force sample's decoding by the serial reader
  thread (its timestamp) to the core dispatching it (every sample);
* arrival -> stop written: from the sample that reached 4 N to the stop
  command's bytes being written to the port (every clamp).

Load: camera at 30 fps (synthetic 1280x720, JPEG) with vision, and recording
on. Baseline in the same run: camera 1 fps at 160x120 and no log. The
emulator runs in a process of its own (``teapluck-device-sim``), as the
firmware runs on its own MCU: it does not share the host's GIL.
Goal: p99 <= 1 ms (one sample period at 1 kHz).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from simhelpers import small_config  # noqa: E402
from teapluck.drivers.finger import Stop  # noqa: E402
from teapluck.drivers.serial_finger import SerialFinger  # noqa: E402
from teapluck.runtime.clock import MonotonicClock  # noqa: E402
from teapluck.runtime.events import ForceSample  # noqa: E402
from teapluck.runtime.live import run_live  # noqa: E402


class TimedFinger(SerialFinger):
    """Notes when the stop that ends a clamp is written to the port."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.pending: int | None = None
        self.stop_latency_ns: list[int] = []
        self.last_force_t: int = 0

    def send(self, cmd) -> None:
        if isinstance(cmd, Stop) and set(cmd.motors) == {"a_switch", "b_switch"}:
            self.pending = self.last_force_t
        super().send(cmd)

    def _write(self, frame: bytes, connect: bool = False) -> None:
        super()._write(frame, connect)
        if self.pending is not None:
            self.stop_latency_ns.append(self.clock.now_ns() - self.pending)
            self.pending = None


def measure(plucks: int, heavy: bool) -> tuple[np.ndarray, np.ndarray]:
    cam = {"width": 1280, "height": 720, "fps": 30.0} if heavy else {"width": 160, "height": 120, "fps": 1.0}
    cfg = small_config(run={"plucks": plucks}, camera=cam, timeouts={"sensor_stale_ms": 500.0,
                                                                      "detect_s": 30.0})
    clock = MonotonicClock()
    dispatch: list[int] = []
    with tempfile.TemporaryDirectory() as d:
        link = Path(d) / "finger"
        emu = subprocess.Popen([sys.executable, "-m", "teapluck.drivers.emulator", "--seed", "7",
                                "--link", str(link)], stdout=subprocess.PIPE, text=True)
        port = emu.stdout.readline().strip()
        finger = TimedFinger(port, clock, force_rate_hz=1000)
        cfg.finger.port = port

        def wrap(rec):
            from teapluck.runtime.recorder import Recorder

            class Probe(Recorder):
                def input(self, seq, ev):
                    if isinstance(ev, ForceSample):
                        dispatch.append(clock.now_ns() - ev.t_ns)
                        finger.last_force_t = ev.t_ns
                    rec.input(seq, ev)

                def output(self, kind, data):
                    rec.output(kind, data)

                def frame(self, *a):
                    rec.frame(*a)

                def summary(self, data):
                    rec.summary(data)

                def close(self):
                    rec.close()
            return Probe()

        log = Path(d) / "lat.mcap" if heavy else None
        try:
            res, code = run_live(cfg, log, finger=finger, install_signals=False, clock=clock,
                                 recorder_wrap=wrap)
        finally:
            emu.terminate()
            emu.communicate(timeout=30)
        if code != 0:
            print(f"  (run ended: {res.exit_reason})")
    return np.asarray(dispatch) / 1e6, np.asarray(finger.stop_latency_ns) / 1e6


def fmt(name: str, x: np.ndarray) -> str:
    if x.size == 0:
        return f"{name:28s} (no data)"
    return (f"{name:28s} n={x.size:6d}  p50 {np.percentile(x, 50):.3f} ms  "
            f"p99 {np.percentile(x, 99):.3f} ms  max {x.max():.3f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plucks", type=int, default=10)
    a = ap.parse_args()
    t0 = time.monotonic()
    for label, heavy in (("baseline (1 fps, no log)", False), ("camera 30 fps 720p + recording", True)):
        d, st = measure(a.plucks, heavy)
        print(label)
        print("  " + fmt("arrival -> dispatch", d))
        print("  " + fmt("arrival -> stop written", st))
    print(f"({time.monotonic() - t0:.0f} s)")


if __name__ == "__main__":
    main()
