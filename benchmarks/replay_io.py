"""Benchmark: the replay's I/O tricks against the plain path, side by side.

Converts logs with ``teapluck-replay --save`` (each run in a fresh
subprocess, imports included) in up to four variants, interleaved round by
round (the order rotates every round, the machine is shared and drifts):

* ``shipped``  -- both tricks on: the ``O_DIRECT`` FIFO writer
  (:mod:`teapluck.replays.rrdfile`, where the file system takes it;
  ``--direct-io``, opt-in) and the page-cache probe and drop of the log
  behind the walk (opt-in too);
* ``rerun-writer`` -- Rerun writes the ``.rrd`` itself (``rr.save`` to the
  path), the cache drop as shipped;
* ``no-drop`` -- the ``O_DIRECT`` writer, the log's pages left in the cache;
* ``plain`` -- neither: Rerun's own writer, the page cache left alone.

Where the converter has no such trick any more, the variant that needs it is
reported as "n/a" and skipped. The log is put in the page cache (``warm``:
read through once) or out of it (``cold``: ``POSIX_FADV_DONTNEED``) before
every run, outside the timing; after every run the output is deleted and
``os.sync()`` runs, also outside the timing, so one run's write-back does
not land in the next one's. The figures: seconds, x real time (the log's
own span / seconds), peak RSS (``ru_maxrss``), user and system CPU, and the
same round's ratio to ``plain``.

``--tile N`` makes a log N times as long from a given one, for when a long
sim run takes too long to record on a loaded machine: the header, metadata
and data records of the log, then its chunks and message indexes N-1 times
more, byte for byte, and an end without a summary section. The bytes per
minute of log and the mix of channels are the sim run's own; the log times
repeat (nothing here reads them but the span, which is N times the log's).

Usage::

    python benchmarks/replay_io.py --make DIR            # sim logs of 10 and 60 minutes in DIR (kept)
    python benchmarks/replay_io.py DIR/sim_10min.mcap DIR/sim_60min.mcap --repeat 3 --cache warm cold
    python benchmarks/replay_io.py --tile 6 DIR/sim_10min.mcap     # writes DIR/sim_10min_x6.mcap, converts it
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

from replay_convert import set_cache  # benchmarks/: the log in or out of the page cache

VARIANTS = ("shipped", "rerun-writer", "no-drop", "plain")
SIM_SECONDS_PER_PLUCK = 2.26  # a --sim pluck's span of log time with the default configuration


def _patch(variant: str) -> bool:
    """Switch the tricks off in this process as ``variant`` says; False if
    the converter has no such trick to switch."""
    if variant in ("rerun-writer", "plain"):
        try:
            from teapluck.replays import rrdfile
        except ImportError:
            return variant == "plain"
        rrdfile.DirectRrdFile.open = classmethod(lambda cls, path: None)  # type: ignore[method-assign]
    if variant in ("no-drop", "plain"):
        try:
            from teapluck.replays.logs import pagecache
            pagecache.mostly_uncached = lambda fh, probes=32: False
        except ImportError:
            try:  # a tree from before the reader's split
                from teapluck.replays import logfile
                logfile._mostly_uncached = lambda fh, probes=32: False  # type: ignore[attr-defined]
            except (ImportError, AttributeError):
                return variant == "plain"
    return True


def child(variant: str, log: str, out: str) -> None:
    """In the measuring subprocess: convert once, print the figures as JSON."""
    t0 = time.perf_counter()
    if not _patch(variant):
        print(json.dumps({"skipped": True}))
        return
    from teapluck.replays.cli import main

    direct = ["--direct-io"] if variant in ("shipped", "no-drop") else []  # the O_DIRECT writer is opt-in now
    rc = main([*direct, "--save", out, "--quiet", "--progress", "never", log])
    dt = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({"rc": rc, "seconds": dt, "peak_rss_mb": ru.ru_maxrss / 1024,
                      "user_s": ru.ru_utime, "sys_s": ru.ru_stime}))


def log_span_s(log: Path) -> float:
    """The log's span of log time, from its MCAP statistics (a tiled log's
    from the file :func:`tile_log` left beside it)."""
    side = log.with_suffix(".span.json")
    if side.exists():
        return float(json.loads(side.read_text())["span_s"])
    from mcap.reader import make_reader

    with open(log, "rb") as fh:
        st = make_reader(fh).get_summary().statistics
    return (st.message_end_time - st.message_start_time) / 1e9


_REC = struct.Struct("<BQ")
OP_CHUNK, OP_MESSAGE_INDEX, OP_DATA_END, OP_FOOTER = 0x06, 0x07, 0x0F, 0x02
MAGIC = b"\x89MCAP0\r\n"


def tile_log(src: Path, times: int) -> Path:
    """``src`` N times over (module docstring), next to it; kept and reused."""
    dst = src.with_name(f"{src.stem}_x{times}.mcap")
    if dst.exists():
        return dst
    span = log_span_s(src) * times
    with open(src, "rb") as fh, open(dst, "wb") as out:
        head = fh.read(8)
        assert head == MAGIC, f"{src}: not an MCAP file"
        out.write(head)
        data_start = 8
        chunks: list[tuple[int, int]] = []  # (offset, length) of each chunk and message index record
        while True:
            at = fh.tell()
            rec = fh.read(9)
            if len(rec) < 9:
                raise SystemExit(f"{src}: ends before its data end record")
            op, length = _REC.unpack(rec)
            if op == OP_DATA_END:
                break
            if op in (OP_CHUNK, OP_MESSAGE_INDEX):
                chunks.append((at, 9 + length))
            fh.seek(length, 1)
        data_end = at
        fh.seek(data_start)
        _copy(fh, out, data_end - data_start)
        for _ in range(times - 1):
            for off, n in chunks:
                fh.seek(off)
                _copy(fh, out, n)
    with open(dst, "ab") as out:
        out.write(_REC.pack(OP_DATA_END, 4) + b"\0" * 4)
        out.write(_REC.pack(OP_FOOTER, 20) + b"\0" * 20)
        out.write(MAGIC)
    dst.with_suffix(".span.json").write_text(json.dumps({"span_s": span, "from": str(src), "times": times}))
    return dst


def _copy(fh, out, n: int) -> None:
    while n > 0:
        b = fh.read(min(n, 8 << 20))
        if not b:
            raise SystemExit("short read while tiling")
        out.write(b)
        n -= len(b)


def make_logs(folder: Path, minutes: list[float]) -> list[Path]:
    """Sim logs of about ``minutes`` each (``teapluck-run --sim --plucks N``), kept in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    run = Path(sys.executable).with_name("teapluck-run")
    logs = []
    for m in minutes:
        log = folder / f"sim_{m:g}min.mcap"
        if not log.exists():
            plucks = max(1, round(m * 60 / SIM_SECONDS_PER_PLUCK))
            subprocess.run([str(run), "--sim", "--plucks", str(plucks), "--seed", "1", "--log", str(log),
                            "--quiet"], check=True)
        logs.append(log)
    return logs


def measure(variant: str, log: Path, out: Path) -> dict | None:
    p = subprocess.run([sys.executable, __file__, "--child", variant, str(log), str(out)],
                       capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{variant} conversion of {log} failed: {p.stderr[-2000:]}")
    r = json.loads(p.stdout.strip().splitlines()[-1])
    if out.exists():
        out.unlink()
    os.sync()
    return None if r.get("skipped") else r


def bench(log: Path, cache: str, repeat: int, out_dir: Path, chosen: tuple[str, ...] = VARIANTS) -> list[tuple]:
    span = log_span_s(log)
    variants = [v for v in chosen if cache == "cold" or v not in ("no-drop",)]
    if cache == "warm":  # a cached log is never dropped: 'rerun-writer' is 'plain' there
        variants = [v for v in variants if v != "rerun-writer"]
    runs: dict[str, list[dict]] = {v: [] for v in variants}
    ratios: dict[str, list[float]] = {v: [] for v in variants}
    out = out_dir / (log.stem + ".bench.rrd")
    for k in range(repeat):
        order = variants[k % len(variants):] + variants[:k % len(variants)]
        got: dict[str, dict] = {}
        for v in order:
            set_cache(log, cache)
            r = measure(v, log, out)
            if r is None:
                continue
            got[v] = r
            runs[v].append(r)
            print(f"{log.name} {cache} round {k + 1} {v:>12}: {r['seconds']:.2f} s, peak RSS "
                  f"{r['peak_rss_mb']:.0f} MB, user {r['user_s']:.1f} s, sys {r['sys_s']:.1f} s", flush=True)
        for v, r in got.items():
            if "plain" in got:
                ratios[v].append(r["seconds"] / got["plain"]["seconds"])
    rows = []
    for v in variants:
        if not runs[v]:
            rows.append((log.name, cache, v, None))
            continue
        secs = [r["seconds"] for r in runs[v]]
        med = statistics.median(secs)
        rows.append((log.name, cache, v, {
            "n": len(secs), "median_s": med, "min_s": min(secs), "max_s": max(secs), "x_realtime": span / med,
            "peak_rss_mb": max(r["peak_rss_mb"] for r in runs[v]),
            "sys_s": statistics.median(r["sys_s"] for r in runs[v]),
            "ratio": statistics.median(ratios[v]) if ratios[v] else None}))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("logs", nargs="*", type=Path, help="logs to convert")
    ap.add_argument("--make", type=Path, metavar="DIR", help="write (or reuse) sim logs of --minutes in DIR and "
                    "convert those")
    ap.add_argument("--minutes", type=float, nargs="+", default=[10, 60])
    ap.add_argument("--repeat", type=int, default=3, help="rounds per log and cache state (median reported)")
    ap.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS),
                    help="the variants to run (default: all that apply)")
    ap.add_argument("--cache", nargs="+", choices=("warm", "cold"), default=["warm", "cold"])
    ap.add_argument("--tile", type=int, metavar="N", help="convert each given log made N times as long "
                    "(--tile, module docstring) instead of the log itself")
    ap.add_argument("--rrd-dir", type=Path, help="where the .rrd files go (default: next to each log)")
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(*args.child)
        return 0
    logs = list(args.logs) + (make_logs(args.make, args.minutes) if args.make else [])
    if args.tile:
        logs = [tile_log(log, args.tile) for log in logs]
    if not logs:
        ap.error("give logs to convert, or --make DIR")
    rows = []
    for log in logs:
        for cache in args.cache:
            rows += bench(log, cache, args.repeat, args.rrd_dir or log.parent, tuple(args.variants))
    print("\nlog  cache  variant  runs  median s (min-max)  x real time  peak RSS MB  sys s  ratio to plain "
          "(same round, median)")
    for name, cache, v, r in rows:
        if r is None:
            print(f"{name}  {cache}  {v}  n/a (no such trick in this tree)")
            continue
        ratio = f"{r['ratio']:.2f}" if r["ratio"] is not None else "-"
        print(f"{name}  {cache}  {v}  {r['n']}  {r['median_s']:.2f} ({r['min_s']:.2f}-{r['max_s']:.2f})  "
              f"{r['x_realtime']:.0f}x  {r['peak_rss_mb']:.0f}  {r['sys_s']:.2f}  {ratio}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
