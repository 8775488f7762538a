"""Sustained force stream over the pseudo-terminal: rate, gaps, lateness.

Runs the emulated firmware at ``--rate`` (default 2000 Hz) for
``--seconds`` (default 60) into SerialFinger, and reports samples received
against expected, sequence gaps, CRC errors, gaps in device time between
consecutive samples, and how late samples reached the sink (host clock at
decode minus device time, relative to the best).

    python benchmarks/link_stream.py [--seconds 60] [--rate 2000]
"""
from __future__ import annotations

import argparse
import threading

import numpy as np

from teapluck.drivers.emulator import Emulator
from teapluck.drivers.serial_finger import SerialFinger
from teapluck.vocab.clock import MonotonicClock
from teapluck.vocab.events import ForceSample


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=int, default=2000)
    args = ap.parse_args()
    dev_us: list[int] = []
    host_ns: list[int] = []

    def sink(ev) -> None:
        if isinstance(ev, ForceSample):
            dev_us.append(ev.device_us)
            host_ns.append(ev.t_ns)

    done = threading.Event()
    with Emulator(seed=0) as emu:
        f = SerialFinger(emu.port, MonotonicClock(), force_rate_hz=args.rate)
        f.connect(sink)
        try:
            n0 = len(dev_us)  # samples at the default rate, before SET_RATE took effect
            done.wait(args.seconds)
            c = f.counters()
        finally:
            f.close()
    us = np.array(dev_us[n0 + 10:], dtype=np.int64)
    d = np.diff(us)
    period = round(1e6 / args.rate)
    late = (np.array(host_ns[n0 + 10:]) // 1000 - us)
    late -= late.min()
    expected = int((us[-1] - us[0]) / period) + 1
    print(f"rate {args.rate} Hz for {args.seconds:g} s over {emu.port}")
    print(f"samples {len(us)} (expected {expected} from device time), "
          f"missing {expected - len(us)}, device-time steps != {period} us: {int((d != period).sum())}")
    print(f"seq_gaps {c['seq_gaps']}  frames_missed {c['frames_missed']}  crc_errors {c['crc_errors']}  "
          f"frames {c['frames']}  bytes_in {c['bytes_in']}")
    print(f"sample delivery lateness (relative): p50 {np.percentile(late, 50) / 1e3:.2f} ms  "
          f"p99 {np.percentile(late, 99) / 1e3:.2f} ms  max {late.max() / 1e3:.2f} ms")
    print(f"emulator: {emu.counters}")
    ok = c["seq_gaps"] == 0 and expected == len(us)
    print("PASS: zero sequence gaps" if ok else "FAIL: gaps in the stream")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
