"""Longer log fuzzing than the test suite's (``tests/replays/test_log_fuzz.py``):
many damaged copies of every golden log, each through --check, --summary
and (with --save) the Rerun conversion; prints how each mode ended, and
every traceback or hang (there should be none).

    python benchmarks/log_fuzz.py [--seed 1] [--cuts 56] [--flips 60] [--payloads 12] [--save]
"""
from __future__ import annotations

import argparse
import collections
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tests" / "replays")]

from logmutate import fuzz_variants  # noqa: E402
from test_log_fuzz import run_mode  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cuts", type=int, default=56)
    ap.add_argument("--flips", type=int, default=60)
    ap.add_argument("--payloads", type=int, default=12)
    ap.add_argument("--save", action="store_true", help="also convert every variant to .rrd (slow)")
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    modes = [["--check"], ["--summary"]] + ([["--save", "{tmp}/f.rrd", "--quiet", "--masks", "none"]] if a.save else [])
    ends: dict[str, collections.Counter] = {m[0]: collections.Counter() for m in modes}
    bad: list[str] = []
    t0 = time.perf_counter()
    n = 0
    with tempfile.TemporaryDirectory() as tmp:
        for golden in sorted((ROOT / "tests" / "golden").glob("*.mcap")):
            folder = Path(tmp) / golden.stem
            folder.mkdir()
            for path in fuzz_variants(golden, folder, rng, a.cuts, a.flips, a.payloads):
                for m in modes:
                    args = [x.format(tmp=tmp) for x in m] + [str(path)]
                    err = io.StringIO()
                    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                        code, why = run_mode(args)
                    n += 1
                    if code is None or "Traceback" in err.getvalue():
                        bad.append(f"{m[0]} {golden.stem}/{path.name}: {why or err.getvalue()[-300:]}")
                    ends[m[0]][code] += 1
                path.unlink()
    dt = time.perf_counter() - t0
    print(f"{n} replays of damaged logs in {dt:.0f} s ({1e3 * dt / max(n, 1):.0f} ms each on average)")
    for m, c in ends.items():
        print(f"  {m:<10} " + ", ".join(f"exit {k}: {v}" for k, v in sorted(c.items(), key=str)))
    print(f"tracebacks or hangs: {len(bad)}")
    for b in bad[:20]:
        print("  " + b)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
