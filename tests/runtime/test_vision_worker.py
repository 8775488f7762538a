"""Vision off the core: the latest frame is analysed, the result is an event;
in virtual time, a modelled latency keeps runs and replays identical."""
from __future__ import annotations

import queue
import threading

import numpy as np
from simhelpers import small_config

from teapluck.drivers.camera import Frame
from teapluck.replays.check import check_log
from teapluck.replays.logs import LogReader
from teapluck.runtime.run import run_sim
from teapluck.runtime.vision_worker import SimVision, VisionWorker
from teapluck.vocab.clock import VirtualClock

IMG = np.zeros((4, 4, 3), np.uint8)


def _frame(i: int, t_ms: int = 0) -> Frame:
    return Frame(i, t_ms * 1_000_000, IMG)


class _Gate:
    """An analyse() that reports which frame it started on and waits to be let go."""

    def __init__(self) -> None:
        self.started: queue.Queue[int] = queue.Queue()
        self.go = threading.Semaphore(0)

    def __call__(self, frame: Frame):
        self.started.put(frame.index)
        assert self.go.acquire(timeout=10)
        if frame.index == 99:
            raise ValueError("bad frame")
        return ()


def test_worker_takes_the_latest_frame_and_never_queues():
    gate, out = _Gate(), queue.Queue()
    clock = VirtualClock()
    w = VisionWorker(gate, out.put, clock).start()
    try:
        w.offer(_frame(1, 10))
        assert gate.started.get(timeout=10) == 1  # busy on frame 1
        for i in (2, 3, 4):
            w.offer(_frame(i, 10 * i))  # the camera goes on; only the newest waits
        clock.advance_to(95_000_000)
        gate.go.release()
        d = out.get(timeout=10)
        assert (d.frame_index, d.frame_t_ns, d.t_ns) == (1, 10_000_000, 95_000_000)
        assert gate.started.get(timeout=10) == 4  # frames 2 and 3 were never analysed
        gate.go.release()
        assert out.get(timeout=10).frame_index == 4
        assert (w.analysed, w.skipped) == (2, 2)
    finally:
        gate.go.release()
        w.close()


def test_worker_lets_frames_go_while_not_wanted_and_survives_a_failure():
    gate, out = _Gate(), queue.Queue()
    wanted, asked = [False], threading.Event()

    def looking() -> bool:
        asked.set()
        return wanted[0]

    w = VisionWorker(gate, out.put, VirtualClock(), looking).start()
    try:
        w.offer(_frame(1))
        assert asked.wait(10)  # the worker looked at frame 1 and let it go
        wanted[0] = True
        w.offer(_frame(99))  # raises
        assert gate.started.get(timeout=10) == 99
        gate.go.release()
        w.offer(_frame(3))
        assert gate.started.get(timeout=10) == 3
        gate.go.release()
        assert out.get(timeout=10).frame_index == 3
        assert w.failed == 1 and "frame 99" in w.error and w.analysed == 1
    finally:
        w.close()
    assert gate.started.empty()  # frame 1 came while nobody looked: never analysed


def test_sim_vision_models_latency_and_the_latest_frame():
    v = SimVision(lambda f: (), latency_ns=80_000_000)
    v.offer(_frame(0, 0))
    assert v.due() == 80_000_000
    for i in (1, 2):
        v.offer(_frame(i, 33 * i))
    d = v.complete(80_000_000)
    assert (d.t_ns, d.frame_index, d.frame_t_ns) == (80_000_000, 0, 0)
    assert v.due() == 160_000_000  # started on frame 2 as soon as it was free
    assert v.complete(160_000_000).frame_index == 2 and v.due() is None and v.skipped == 1


def test_sim_run_with_vision_latency_is_deterministic_and_replays(tmp_path):
    cfg = small_config(sim={"vision_latency_ms": 80.0})
    logs, payloads = [tmp_path / "a.mcap", tmp_path / "b.mcap"], []
    for log in logs:
        res = run_sim(cfg, log)
        assert res.exit_reason == "completed 3 attempts" and res.summary["counts"]["success"] >= 2
        dets = [m.data for m in LogReader(log).messages({"/vision/detections"})]
        payloads.append(dets)
    a = payloads[0]
    assert a == payloads[1]
    lag = [d["t_ns"] - d["frame_t_ns"] for d in a]
    assert min(lag) == 80_000_000  # a frame taken while idle: exactly the latency
    assert all(y["t_ns"] - x["t_ns"] >= 80_000_000 for x, y in zip(a, a[1:]))  # one frame at a time
    r = check_log(logs[0])
    assert r.passed, r.divergence and r.divergence.describe()


class _SlowStage:
    """The paper's rule plus heavy OpenCV work (GIL released), standing in
    for a learned model costing several camera periods per frame."""

    def __init__(self, stage, blurs: int) -> None:
        self.stage, self.blurs = stage, blurs
        self.buf = np.random.default_rng(0).integers(0, 255, (1080, 1920, 3), dtype=np.uint8)
        self.identity = stage.identity

    def __call__(self, bgr):
        import cv2

        for _ in range(self.blurs):
            cv2.GaussianBlur(self.buf, (31, 31), 0)
        return self.stage(bgr)


def test_live_frames_keep_their_rate_while_a_slow_model_runs(tmp_path):
    import time

    from teapluck.drivers.emulator import Emulator
    from teapluck.runtime.live import run_live
    from teapluck.vision.stage import VisionStage

    base = VisionStage.from_config(small_config().vision)
    slow = _SlowStage(base, 1)
    t0 = time.perf_counter()
    slow(np.zeros((240, 320, 3), np.uint8))
    one = time.perf_counter() - t0
    slow.blurs = max(1, int(0.25 / max(one, 1e-3)))  # about 250 ms a frame: 5 camera periods at 20 fps
    cfg = small_config(run={"plucks": 1}, camera={"fps": 20.0},
                       timeouts={"sensor_stale_ms": 500.0, "detect_s": 30.0})
    log = tmp_path / "slow.mcap"
    with Emulator(seed=3) as emu:
        cfg.finger.port = emu.port
        res, code = run_live(cfg, log, install_signals=False, stage=slow)
    assert (code, res.exit_reason) == (0, "completed 1 attempts")
    frames = sum(1 for _ in LogReader(log).messages({"/camera/image"}))
    dets = [m.data for m in LogReader(log).messages({"/vision/detections"})]
    assert dets and frames > 2 * len(dets)  # recorded at the camera's rate, analysed when free
    assert all(d["t_ns"] > d["frame_t_ns"] for d in dets)  # stamped when the result was ready
    assert res.summary["vision"]["analysed"] >= len(dets)  # (one more may finish as the run ends)
    r = check_log(log)
    assert r.passed, r.divergence and r.divergence.describe()
