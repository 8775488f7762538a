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

``--slow-vision``: the same 30 fps load twice more, with vision analysing
every frame it can in every state (the runtime itself looks only while
detecting: this is the worst case for the force path) -- once with the paper
rule, once with a slow model: by default the paper rule plus OpenCV work
(GIL released, one thread, as onnxruntime on one core) to ``--vision-ms``
per frame, standing in for the learned model; ``--set vision.model=...``
runs a real model instead. Prints the force path for both, their ratio, and
what the vision worker did (frames analysed and skipped, mean time per
frame) against the frames recorded.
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

from teapluck.drivers.serial_finger import SerialFinger  # noqa: E402
from teapluck.runtime.config import parse_value  # noqa: E402
from teapluck.runtime.live import run_live  # noqa: E402
from teapluck.vocab.clock import MonotonicClock  # noqa: E402
from teapluck.vocab.commands import Stop  # noqa: E402
from teapluck.vocab.events import ForceSample  # noqa: E402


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


class SlowStage:
    """A vision stage costing about ``ms`` per frame in C code that releases
    the GIL (OpenCV blurs of a 1080p buffer), then the wrapped stage's answer."""

    def __init__(self, stage, ms: float) -> None:
        import cv2

        self.stage, self.identity = stage, stage.identity
        self.buf = np.random.default_rng(0).integers(0, 255, (1080, 1920, 3), dtype=np.uint8)
        t0 = time.perf_counter()
        for _ in range(5):
            cv2.GaussianBlur(self.buf, (15, 15), 0)
        per = (time.perf_counter() - t0) / 5
        self.blurs = max(1, round(ms / 1e3 / per))

    def __call__(self, bgr):
        import cv2

        for _ in range(self.blurs):
            cv2.GaussianBlur(self.buf, (15, 15), 0)
        return self.stage(bgr)


def measure(plucks: int, heavy: bool, stage=None, every_frame: bool = False,
            sets: list[str] = ()) -> tuple[np.ndarray, np.ndarray, dict]:
    import teapluck.runtime.live as live

    cam = {"width": 1280, "height": 720, "fps": 30.0} if heavy else {"width": 160, "height": 120, "fps": 1.0}
    cfg = small_config(run={"plucks": plucks}, camera=cam, timeouts={"sensor_stale_ms": 500.0,
                                                                      "detect_s": 30.0})
    for item in sets:
        key, _, val = item.partition("=")
        cfg.set(key, parse_value(val))
    cfg.check()
    looking = live.looking
    if every_frame:
        live.looking = lambda machine: (lambda: True)
    clock = MonotonicClock()
    dispatch: list[int] = []
    frames = [0]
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
                    frames[0] += 1
                    rec.frame(*a)

                def summary(self, data):
                    rec.summary(data)

                def close(self):
                    rec.close()
            return Probe()

        log = Path(d) / "lat.mcap" if heavy else None
        t0 = clock.now_ns()
        try:
            res, code = run_live(cfg, log, finger=finger, install_signals=False, clock=clock,
                                 recorder_wrap=wrap, stage=stage)
        finally:
            live.looking = looking
            emu.terminate()
            emu.communicate(timeout=30)
        if code != 0:
            print(f"  (run ended: {res.exit_reason})")
    info = {"frames": frames[0], "seconds": (clock.now_ns() - t0) / 1e9, "vision": res.summary.get("vision", {})}
    return np.asarray(dispatch) / 1e6, np.asarray(finger.stop_latency_ns) / 1e6, info


def fmt(name: str, x: np.ndarray) -> str:
    if x.size == 0:
        return f"{name:28s} (no data)"
    return (f"{name:28s} n={x.size:6d}  p50 {np.percentile(x, 50):.3f} ms  "
            f"p99 {np.percentile(x, 99):.3f} ms  max {x.max():.3f} ms")


def vision_line(info: dict) -> str:
    v = info["vision"]
    return (f"  vision: {v.get('analysed', 0)} frames analysed, {v.get('skipped', 0)} skipped while busy, "
            f"mean {v.get('mean_ms')} ms; {info['frames']} frames recorded in {info['seconds']:.1f} s "
            f"({info['frames'] / max(info['seconds'], 1e-9):.1f} fps)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plucks", type=int, default=10)
    ap.add_argument("--slow-vision", action="store_true",
                    help="also run the 30 fps load with vision on every frame it can: the paper rule, then a "
                         "slow model (same run)")
    ap.add_argument("--vision-ms", type=float, default=80.0,
                    help="--slow-vision: the emulated model's cost per frame (default 80 ms)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="--slow-vision: run this vision configuration as the slow model instead of the "
                         "emulation (e.g. --set vision.model=default)")
    a = ap.parse_args()
    t0 = time.monotonic()
    cases = [("baseline (1 fps, no log)", dict(heavy=False)), ("camera 30 fps 720p + recording", dict(heavy=True))]
    if a.slow_vision:
        import cv2

        from teapluck.vision.stage import VisionStage

        cv2.setNumThreads(1)  # the model's work on one core, as onnxruntime with one intra-op thread
        if a.set:
            slow_cfg = small_config()
            for item in a.set:
                key, _, val = item.partition("=")
                slow_cfg.set(key, parse_value(val))
            slow, what = VisionStage.from_config(slow_cfg.check().vision), " ".join(a.set)
        else:
            slow = SlowStage(VisionStage.from_config(small_config().vision), a.vision_ms)
            what = f"emulated model, {a.vision_ms:g} ms/frame of OpenCV work"
        cases += [("  ... vision on every frame: paper rule", dict(heavy=True, every_frame=True)),
                  (f"  ... vision on every frame: {what}", dict(heavy=True, every_frame=True, stage=slow))]
    rows = []
    for label, kw in cases:
        d, st, info = measure(a.plucks, **kw)
        rows.append((label, d))
        print(label)
        print("  " + fmt("arrival -> dispatch", d))
        print("  " + fmt("arrival -> stop written", st))
        if kw.get("every_frame"):
            print(vision_line(info))
    if a.slow_vision and rows[-1][1].size and rows[-2][1].size:
        (_, rule), (_, model) = rows[-2], rows[-1]
        print("slow model / paper rule, arrival -> dispatch: "
              f"p50 {np.percentile(model, 50) / np.percentile(rule, 50):.2f}x, "
              f"p99 {np.percentile(model, 99) / np.percentile(rule, 99):.2f}x")
    print(f"({time.monotonic() - t0:.0f} s)")


if __name__ == "__main__":
    main()
