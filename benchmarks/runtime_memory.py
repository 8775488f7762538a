"""Resident memory over a long simulated run: nothing may grow with its length.

Runs the real machine on the simulated rig (virtual time, no log, a small
camera) for ``--plucks`` attempts and samples the process's resident memory
(``/proc/self/status`` VmRSS) every ``--every`` attempts. Flat means: the
last sample within 10 % of the one after warm-up (the baseline, same run).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from simhelpers import small_config  # noqa: E402
from teapluck.runtime.run import run_sim  # noqa: E402


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plucks", type=int, default=10_000)
    ap.add_argument("--every", type=int, default=500)
    a = ap.parse_args()
    cfg = small_config(run={"plucks": a.plucks}, camera={"width": 320, "height": 240, "fps": 2.0},
                       sim={"shoots": 8, "new_bush_below": 3})
    samples: list[tuple[int, float]] = []

    def on_status(core, machine) -> None:
        n = machine.n_attempts
        if not samples or n >= samples[-1][0] + a.every:
            samples.append((n, rss_mb()))
    t0 = time.monotonic()
    res = run_sim(cfg, None, on_status=on_status, status_period_s=0.0)
    wall = time.monotonic() - t0
    samples.append((res.summary["attempts"], rss_mb()))
    base = next((r for n, r in samples if n >= a.every), samples[0][1])
    for n, r in samples:
        print(f"  after {n:6d} attempts: RSS {r:7.1f} MB")
    print(f"{res.summary['attempts']} attempts in {wall:.0f} s ({res.exit_reason}); "
          f"RSS after warm-up {base:.1f} MB, at the end {samples[-1][1]:.1f} MB "
          f"({100 * (samples[-1][1] / base - 1):+.1f} %); outcomes {res.summary['counts']}")


if __name__ == "__main__":
    main()
