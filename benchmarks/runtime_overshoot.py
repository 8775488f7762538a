"""Clamp-force overshoot above the 4 N target: the stop on the host
(protocol 1) beside the stop on the device (protocol 2's guarded close),
with host latency injected.

Runs the real machine, one pluck per seeded stem (diameters 0.8-2.5 mm, the
study's trial rig), at each injected latency (every command reaches the
motors that much later: the host's dispatch and write delay). The overshoot
is the true clamping force of the upper pair (the physical model's, not a
reading) at its peak before the pull begins, minus the 4 N target; beside it
the force the machine recorded at the stop, and what became of the stems.
Baseline, same run: the host-side stop at the same latency.
"""
from __future__ import annotations

import argparse
import statistics
from collections import Counter

from teapluck.study.trial import TrialParams, _result, build_trial


def trial(seed: int, params: TrialParams) -> tuple[float, float, str]:
    """(true peak clamp force - target, recorded clamp force - target, truth)."""
    core, machine, world = build_trial(seed, params)
    ph = world.physics
    peak = [0.0]

    def watch(ev) -> None:
        if ph.motors[1].pos <= 0.5:  # before A-pull starts lifting: the clamp alone
            peak[0] = max(peak[0], ph._clamp_force(ph.gaps_mm()[0]))
    core.add_listener(watch)
    try:
        reason = core.run()
    finally:
        core.finger.close()
        world.finish()
    res = _result(seed, core, machine, world, reason)
    target = params.clamp_force_n
    recorded = res.clamped_at_n - target if res.clamped_at_n > 0 else float("nan")
    return peak[0] - target, recorded, res.truth


def pct(xs: list[float], q: float) -> float:
    return xs[min(len(xs) - 1, int(q * (len(xs) - 1) + 0.5))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100, help="stems per cell (default 100)")
    ap.add_argument("--latency-ms", default="0,5,20,50,200", help="injected host latencies, ms")
    ap.add_argument("--seed", type=int, default=0, help="first stem seed")
    a = ap.parse_args()
    lats = [float(x) for x in a.latency_ms.split(",")]
    print(f"{a.trials} stems per cell, slow close 2 mm/s, target 4 N; overshoot = true peak clamp force - 4 N")
    print(f"{'latency':>8} {'stop on':>7} {'median':>8} {'p90':>8} {'max':>8} {'recorded med':>13}  outcomes")
    for lat in lats:
        for label, protocol in (("host", 1), ("device", 2)):
            params = TrialParams(latency_ms=lat, protocol=protocol)
            over, rec, truths = [], [], Counter()
            for seed in range(a.seed, a.seed + a.trials):
                o, r, truth = trial(seed, params)
                over.append(o)
                if r == r:
                    rec.append(r)
                truths[truth] += 1
            over.sort()
            rmed = f"{statistics.median(rec):+.3f} N" if rec else "-"
            print(f"{lat:6.0f}ms {label:>7} {statistics.median(over):+7.3f}N {pct(over, 0.9):+7.3f}N "
                  f"{over[-1]:+7.3f}N {rmed:>13}  {dict(truths)}")


if __name__ == "__main__":
    main()
