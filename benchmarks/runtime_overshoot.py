"""Clamp-force overshoot above the 4 N target, at the default closing speed.

Runs the real machine on the simulated rig over many stems (diameters
0.8-2.5 mm) and reports the overshoot (clamp force at the stop minus 4 N, as
the host read it, and the true peak in the physical model). Baseline, same
run: the slow-down disabled (closing at the fast travel speed to contact).
"""
from __future__ import annotations

import argparse
import statistics
from collections import Counter
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from simhelpers import small_config  # noqa: E402
from teapluck.runtime.run import run_sim  # noqa: E402


def overshoots(seed: int, plucks: int, **control) -> tuple[list[float], Counter]:
    cfg = small_config(run={"plucks": plucks}, sim={"seed": seed, "shoots": 12}, control=control,
                       camera={"width": 160, "height": 120, "fps": 5.0})
    res = run_sim(cfg, None)
    target = cfg.control.clamp_force_n
    xs = [a["clamp_force_n"] - target for a in res.attempts if a.get("clamp_force_n", 0) > 0]
    return xs, Counter(a["outcome"] for a in res.attempts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plucks", type=int, default=40)
    ap.add_argument("--seeds", type=int, default=3)
    a = ap.parse_args()
    for label, ctl in (("default profile (slow near contact)", {}),
                       ("baseline: fast all the way", {"slow_close_mm_s": 20.0})):
        xs: list[float] = []
        outcomes: Counter = Counter()
        for seed in range(1, a.seeds + 1):
            x, c = overshoots(seed, a.plucks, **ctl)
            xs += x
            outcomes += c
        xs.sort()
        if xs:
            print(f"{label:38s} n={len(xs):4d}  overshoot median {statistics.median(xs):+.3f} N  "
                  f"p90 {xs[int(0.9 * (len(xs) - 1))]:+.3f} N  max {xs[-1]:+.3f} N")
        else:
            print(f"{label:38s} no clamp reached the pull")
        print(f"{'':38s} outcomes: {dict(outcomes)}")


if __name__ == "__main__":
    main()
