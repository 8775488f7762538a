"""Study throughput: 1,000 trials of the real controller on the simulated finger.

Runs the same 1,000 trials twice in one process: once in-process with one job
(the baseline), once over all CPUs (process pool, chunked), checks that both
give identical results, and prints wall time and trials/s for each. Goal:
<= 60 s for 1,000 trials on a 2-core machine.

    python benchmarks/study_speed.py [--trials 1000] [--jobs J] [--skip-baseline]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from teapluck.study import TrialParams
from teapluck.study.runner import default_jobs, run_study


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=default_jobs())
    ap.add_argument("--skip-baseline", action="store_true", help="only the all-jobs run")
    args = ap.parse_args()
    params = TrialParams()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{args.trials} trials, {default_jobs()} CPUs, load average {load:.2f} at start")
    runs = []
    if not args.skip_baseline:
        runs.append(("1 job (in-process)", 1))
    runs.append((f"{args.jobs} jobs (process pool)", args.jobs))
    results = []
    for name, jobs in runs:
        cpu0 = time.process_time()
        cond, st = run_study(params, args.trials, args.seed, jobs)
        cpu = time.process_time() - cpu0
        results.append(cond)
        ok = "PASS" if st.wall_s <= 60 else "FAIL"
        print(f"{name:<24} wall {st.wall_s:6.2f} s  {st.trials_per_s:6.1f} trials/s  "
              f"{1000 * st.wall_s * jobs / st.trials:5.1f} ms CPU-slot/trial  "
              f"(parent CPU {cpu:.1f} s)  [{ok} <= 60 s]")
    if len(results) == 2:
        same = [t.to_dict() for t in results[0].trials] == [t.to_dict() for t in results[1].trials]
        print(f"identical results across job counts: {same}")
        if not same:
            return 1
    t = results[-1].truth_table()
    print("success " + f"{100 * t['success']['rate']:.1f} % [{100 * t['success']['ci_low']:.1f}, "
          f"{100 * t['success']['ci_high']:.1f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
