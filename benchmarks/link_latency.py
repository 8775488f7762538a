"""Round-trip latency host -> emulator -> host over a pseudo-terminal.

PING/PONG through the real driver (SerialFinger) and the emulated firmware:
what the host sees for "send a frame, get the answer", including the
firmware's loop. Also the ACKed command round trip (``send``).

    python benchmarks/link_latency.py [--n 2000] [--rate 1000]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from teapluck.drivers.emulator import Emulator
from teapluck.drivers.serial_finger import SerialFinger
from teapluck.vocab.clock import MonotonicClock
from teapluck.vocab.commands import Tare


def stats(name: str, xs: list[float]) -> str:
    a = np.array(xs) * 1e3
    return (f"{name:<16} n={len(a)}  p50={np.percentile(a, 50):.3f} ms  "
            f"p99={np.percentile(a, 99):.3f} ms  max={a.max():.3f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="round trips of each kind")
    ap.add_argument("--rate", type=int, default=1000, help="force rate streaming meanwhile (Hz)")
    args = ap.parse_args()
    with Emulator(seed=0) as emu:
        f = SerialFinger(emu.port, MonotonicClock(), force_rate_hz=args.rate)
        f.connect(lambda ev: None)
        try:
            for _ in range(50):  # warm up
                f.ping()
            pings = [f.ping() for _ in range(args.n)]
            cmds = []
            for _ in range(args.n):
                t0 = time.perf_counter()
                f.send(Tare())
                cmds.append(time.perf_counter() - t0)
            print(f"pty {emu.port}, force stream {args.rate} Hz running")
            print(stats("ping/pong", pings))
            print(stats("command/ack", cmds))
            print("host counters:", f.counters())
        finally:
            f.close()


if __name__ == "__main__":
    main()
