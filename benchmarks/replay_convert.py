"""Benchmark: MCAP log -> .rrd conversion speed and peak memory.

Synthesises logs as a live run would write them -- 1 kHz force samples,
100 Hz motor status, 30 fps 1280x720 JPEG frames of a synthetic canopy (with
sensor noise, so they are as large as real ones), a detections input per
frame and a pluck every few seconds (transitions, commands, detector
firings, attempt records) -- written directly with
``McapRecorder(threaded=False)`` (no machine runs for an hour), then converts
each with ``teapluck-replay --save`` in a fresh subprocess and reports

* speed, as run time / conversion time (x real time), and
* the converting process's peak resident memory (``ru_maxrss``), and its
  median resident memory in the second and in the last tenth of the
  conversion (sampled every 50 ms): memory that creeps with the log's
  length shows as a last tenth above the second,

against two baselines measured in the same run: as many bytes written to
the same place the way the converter writes them (the disk's own share),
and **Rerun alone** -- the log's own frames, as many as it holds, sent by
the converter's own frame batcher (``Images``: the same batches, sink
waits and footer) into a fresh recording saved to the same place, in the
same way (:func:`teapluck.replays.viewer.save`), in a fresh process, imports included,
with nothing read from the log while timing. No conversion of the log can
be faster than that floor, so "x real time" is bounded by it on this
machine; the ratio conversion / floor is what the converter's own work
(reading, decoding, the other channels) costs on top.

The frames are 30 distinct noisy JPEGs (one second of video), so that
frames never repeat within an MCAP chunk: zstd finds nothing to compress
in them, as with a real camera.

Usage::

    python benchmarks/replay_convert.py                # 10 and 60 minutes
    python benchmarks/replay_convert.py --minutes 1 10
    python benchmarks/replay_convert.py --keep DIR     # keep the logs (reused when present)
    python benchmarks/replay_convert.py --rrd-dir /dev/shm   # output to RAM: the converter, not the disk
    python benchmarks/replay_convert.py --no-footer          # without Rerun's chunk manifest
    python benchmarks/replay_convert.py --cache cold         # each log evicted from the page cache first

Goals: >= 100x real time for a 10-minute log; peak RSS < 1 GB, and no
higher for 60 minutes than for 10.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

FORCE_HZ, MOTOR_HZ, FPS = 1000, 100, 30
W, H = 1280, 720
PLUCK_EVERY_S = 6


def _frames(n: int = FPS) -> list[bytes]:
    import cv2
    import numpy as np

    from teapluck.drivers.scenes import Scene

    rng = np.random.default_rng(7)
    out = []
    for i in range(n):
        img = Scene.random(np.random.default_rng(i), W, H, 12).render()[0]
        noise = rng.integers(-3, 4, size=img.shape, dtype=np.int16)
        img = np.clip(img.astype(np.int16) + noise, 0, 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        out.append(buf.tobytes())
    return out


def synthesise(path: Path, minutes: float) -> dict:
    """Write a ``minutes``-long log to ``path``; returns its vital statistics."""
    from teapluck.runtime.config import Config
    from teapluck.runtime.recorder import McapRecorder
    from teapluck.vocab.events import Detections, ForceSample, MotorState, MotorStatus
    from teapluck.vocab.targets import Target

    cfg = Config()
    cfg.update({"camera": {"width": W, "height": H, "fps": float(FPS)}})
    frames = _frames()
    rec = McapRecorder(path, {"config": cfg.to_dict(), "seed": 1, "mode": "sim"}, threaded=False)
    target = Target((600, 300, 30, 28), 700, (615.0, 314.0), (615.0, 330.0), 0.93)
    seq = 0
    end_ms = int(minutes * 60_000)
    state = "idle"
    n_frames = 0
    for ms_ in range(end_ms):
        t = ms_ * 1_000_000
        seq += 1
        force_seq = seq  # transitions are caused by force samples (detector firings)
        phase = (ms_ % (PLUCK_EVERY_S * 1000)) / 1000.0
        f = max(0.0, min(4.02, (phase - 2.0) * 6.0)) if 2.0 < phase < 3.5 else 0.01
        rec.input(seq, ForceSample(t, ms_ * 1000, 1200 + int(f * 200), round(f, 6)))
        if ms_ % (1000 // MOTOR_HZ) == 0:
            seq += 1
            pos = int(phase * 400)
            rec.input(seq, MotorStatus(t, ms_ * 1000, (MotorState(pos, True), MotorState(0, False),
                                                       MotorState(pos, True))))
        if (ms_ * FPS) % 1000 < FPS:  # 30 frames per second of log time
            rec.frame(n_frames, t, frames[n_frames % len(frames)], "jpeg")
            seq += 1
            rec.input(seq, Detections(t, n_frames, t, (target,) * 8))
            n_frames += 1
        for at, dest, trig in ((1.0, "cycle_detect", "homed"), (1.2, "cycle_approach", "target_found"),
                               (2.0, "cycle_clamp", "arrived"), (2.7, "cycle_pull", "force_reached"),
                               (3.5, "cycle_open", "separated"), (4.0, "cycle_reset", "released")):
            if abs(phase - at) < 5e-4:
                rec.output("transition", {"seq": force_seq if dest != "cycle_approach" else seq, "t_ns": t, "trigger": trig, "source": state,
                                          "dest": dest, "internal": False, "why": "benchmark"})
                rec.output("command", {"seq": force_seq, "t_ns": t, "name": "move_to", "motor": "a_switch",
                                       "position": 600, "speed": 4000.0})
                state = dest
                if dest == "cycle_reset":
                    rec.output("attempt", {"seq": force_seq, "t_ns": t, "attempt": ms_ // (PLUCK_EVERY_S * 1000) + 1,
                                           "outcome": "success", "target": target.to_dict(), "frame_index": 0,
                                           "clamp_force_n": 4.01, "peak_force_n": 4.3, "pull_mm": 8.0,
                                           "detail": ""})
    rec.summary({"attempts": end_ms // (PLUCK_EVERY_S * 1000), "counts": {}, "success_rate": 1.0,
                 "exit_reason": "benchmark", "t_ns": end_ms * 1_000_000})
    rec.close()
    return {"minutes": minutes, "bytes": path.stat().st_size, "frames": n_frames,
            "jpeg_bytes": sum(map(len, frames)) // len(frames)}


def _rss_sampler(samples: list[float], stop: threading.Event) -> None:
    """Resident memory (MB) every 50 ms, from /proc (Linux; nothing elsewhere)."""
    page = os.sysconf("SC_PAGE_SIZE")
    while not stop.wait(0.05):
        try:
            with open("/proc/self/statm") as f:
                samples.append(int(f.read().split()[1]) * page / 2**20)
        except OSError:
            return


def convert_child(log: str, out: str, extra: list[str]) -> None:
    """In the measuring subprocess: convert, then report time, peak RSS and
    the median RSS over the first and the last tenth of the conversion (a
    creep shows as a last tenth above the first)."""
    from teapluck.replays.cli import main

    samples: list[float] = []
    stop = threading.Event()
    th = threading.Thread(target=_rss_sampler, args=(samples, stop), daemon=True)
    t0 = time.perf_counter()
    th.start()
    rc = main(["--save", out, "--quiet", "--progress", "never", *extra, log])
    dt = time.perf_counter() - t0
    stop.set()
    th.join()
    ru = resource.getrusage(resource.RUSAGE_SELF)
    tenth = max(1, len(samples) // 10)
    first = sorted(samples[tenth:2 * tenth] or samples)  # the first tenth is start-up: imports, first chunks
    last = sorted(samples[-tenth:] or samples)
    print(json.dumps({"rc": rc, "seconds": dt, "peak_rss_mb": ru.ru_maxrss / 1024,
                      "cpu_s": ru.ru_utime + ru.ru_stime,
                      "rss_early_mb": first[len(first) // 2] if first else 0.0,
                      "rss_late_mb": last[len(last) // 2] if last else 0.0}))


def floor_child(log: str, out: str, extra: list[str]) -> None:
    """In the measuring subprocess: the Rerun-alone baseline (module
    docstring). The distinct frames are read from the log before timing; the
    timing includes importing Rerun, as the conversion's does."""
    from mcap.reader import make_reader

    from teapluck.replays.logs import decode_image
    from teapluck.vocab.topics import IMAGE_TOPIC

    with open(log, "rb") as fh:
        reader = make_reader(fh)
        stats = reader.get_summary().statistics
        channels = {c.id: c.topic for c in reader.get_summary().channels.values()}
        n = sum(k for cid, k in stats.channel_message_counts.items() if channels[cid] == IMAGE_TOPIC)
        pool: list[bytes] = []  # the encoded frames, as the converter passes them on
        for _, _, msg in reader.iter_messages(topics=[IMAGE_TOPIC]):
            pool.append(decode_image(msg.data)[1])
            if len(pool) == FPS:
                break
    t0 = time.perf_counter()
    import rerun as rr

    from teapluck.replays import viewer
    from teapluck.replays.view.images import FooterIndex, Images

    footer = "--no-footer" not in extra
    rec = rr.RecordingStream("teapluck", recording_id="floor")
    direct = viewer.save(rec, out, None, write_footer=footer)  # the converter's own way to the file
    images = Images(rec, footer=FooterIndex() if footer else None)
    period = 1_000_000_000 // FPS
    for i in range(n):
        images.add(i * period, pool[i % len(pool)], "jpeg")
    images.flush()
    images.wait()
    rec.flush()
    rec.disconnect()
    if direct is not None:
        direct.close()
    ru = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({"seconds": time.perf_counter() - t0, "frames": n, "peak_rss_mb": ru.ru_maxrss / 1024}))


def measure(log: Path, out: Path, extra: list[str], mode: str = "--child") -> dict:
    p = subprocess.run([sys.executable, __file__, mode, str(log), str(out), *extra],
                       capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"conversion failed: {p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def write_baseline(out: Path, n_bytes: int) -> float:
    """Seconds to write ``n_bytes`` to ``out`` in 2 MB pieces (then delete it)
    the way the converter writes its file (past the page cache where it can,
    :mod:`teapluck.replays.rrdfile`): the output medium's own cost, measured
    in the same run as the conversions."""
    from teapluck.replays.rrdfile import DirectRrdFile

    block = b"\xa5" * (2 << 20)
    t0 = time.perf_counter()
    direct = DirectRrdFile.open(out)
    with open(direct.fifo if direct is not None else out, "wb") as fh:
        left = n_bytes
        while left > 0:
            fh.write(block[:min(left, len(block))])
            left -= len(block)
    if direct is not None:
        direct.close()
    dt = time.perf_counter() - t0
    out.unlink()
    return dt


def set_cache(log: Path, state: str) -> None:
    """Put ``log`` in the page cache (``warm``: read it through once), out of
    it (``cold``: ``POSIX_FADV_DONTNEED``), or leave it (``as-is``), outside
    the timing. Why: the reader treats the two differently
    (:mod:`teapluck.replays.logs.pagecache`, opt-in), and on this host a
    cold log costs more to read; either state is a real use (converting a
    log just looked at, or one copied in), so the benchmark says which."""
    if state == "as-is":
        return
    fd = os.open(log, os.O_RDONLY)
    try:
        if state == "cold":
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        else:
            buf = bytearray(8 << 20)
            while os.readv(fd, [buf]):
                pass
    finally:
        os.close(fd)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, nargs="+", default=[10, 60])
    ap.add_argument("--keep", metavar="DIR", help="keep (and reuse) the synthesised logs here")
    ap.add_argument("--rrd-dir", metavar="DIR", help="write the .rrd files here (e.g. /dev/shm, to measure "
                    "the converter rather than the disk); default: next to the logs")
    ap.add_argument("--max-fps", type=float, metavar="N", help="convert with --max-fps N (frames thinned in "
                    "the recording)")
    ap.add_argument("--no-footer", action="store_true", help="convert with --no-footer (no chunk manifest "
                    "kept in memory)")
    ap.add_argument("--repeat", type=int, default=1, help="convert each log this many times; the median is "
                    "reported (the machine is shared and noisy)")
    ap.add_argument("--cache", choices=("warm", "cold", "as-is"), default="warm",
                    help="the log's state in the page cache before each conversion: 'warm' reads it through "
                    "first, 'cold' evicts it (what converting a log copied in from the rig sees), 'as-is' "
                    "leaves it as the last run did (default: warm)")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--floor-child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        convert_child(args.child[0], args.child[1], args.child[2:])
        return 0
    if args.floor_child:
        floor_child(args.floor_child[0], args.floor_child[1], args.floor_child[2:])
        return 0
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="teapluck-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for minutes in args.minutes:
        log = work / f"synth_{minutes:g}min.mcap"
        if not log.exists():
            t0 = time.perf_counter()
            info = synthesise(log, minutes)
            print(f"synthesised {log} ({info['bytes'] / 1e9:.2f} GB, {info['frames']} frames of "
                  f"~{info['jpeg_bytes'] / 1e3:.0f} kB) in {time.perf_counter() - t0:.0f} s", flush=True)
        out = Path(args.rrd_dir or work) / f"synth_{minutes:g}min.rrd"
        extra = (["--max-fps", f"{args.max_fps:g}"] if args.max_fps else []) + (["--no-footer"] if args.no_footer else [])
        runs, floors = [], []
        for _ in range(max(1, args.repeat)):  # conversion and floor interleaved: the host drifts
            set_cache(log, args.cache)
            r = measure(log, out, extra)
            speed = minutes * 60 / r["seconds"]
            print(f"{minutes:g} min: converted in {r['seconds']:.2f} s = {speed:.0f}x real time, "
                  f"peak RSS {r['peak_rss_mb']:.0f} MB (median {r['rss_early_mb']:.0f} MB in the 2nd tenth, "
                  f"{r['rss_late_mb']:.0f} MB in the last), CPU {r['cpu_s']:.1f} s (rc {r['rc']})", flush=True)
            runs.append((r, out.stat().st_size))
            out.unlink()
            f = measure(log, out, extra, "--floor-child")
            print(f"{minutes:g} min: Rerun alone, {f['frames']} frames in {f['seconds']:.2f} s = "
                  f"{minutes * 60 / f['seconds']:.0f}x real time", flush=True)
            floors.append(f["seconds"])
            out.unlink()
        runs.sort(key=lambda x: x[0]["seconds"])
        r, rrd_bytes = runs[len(runs) // 2]
        floor = sorted(floors)[len(floors) // 2]
        rows.append((minutes, log.stat().st_size, r["seconds"], minutes * 60 / r["seconds"],
                     max(x[0]["peak_rss_mb"] for x in runs), rrd_bytes, write_baseline(out, rrd_bytes),
                     floor))
        if not args.keep:
            log.unlink()
    cache = {"warm": "read through just before", "cold": "evicted from the page cache before",
             "as-is": "left as the last run left it before"}[args.cache]
    print(f"\n(the log {cache} each conversion;\n"
          " median seconds, highest peak RSS over the repeats; 'write s': the baseline of writing as many\n"
          " bytes to the same place in 2 MB writes as the converter writes, i.e. what the disk alone costs; 'Rerun s' / 'Rerun x':\n"
          " the median of the Rerun-alone baseline, the log's frames through the converter's frame batcher and\n"
          " nothing else, i.e. the fastest any conversion can be here; 'ratio': seconds / Rerun s)")
    print("minutes  log GB  seconds  x realtime  peak RSS MB  rrd GB  write s  Rerun s  Rerun x  ratio")
    for m, b, s, x, rss, rb, w, fl in rows:
        print(f"{m:>7g}  {b / 1e9:>6.2f}  {s:>7.2f}  {x:>10.0f}  {rss:>11.0f}  {rb / 1e9:>6.2f}  {w:>7.2f}"
              f"  {fl:>7.2f}  {m * 60 / fl:>7.0f}  {s / fl:>5.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
