"""What validating every decoded message against its schema costs: a
reader pass (every JSON message decoded: what --check, --summary and
--what-if do) and a --save conversion, each interleaved with the same work
with the check switched off (the same-run baseline). Medians and ratios.

    python benchmarks/log_validation.py [--repeats 5]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    from teapluck.replays import logs as logfile
    from teapluck.replays.cli import main as replay_main
    from teapluck.replays.logs import LogReader

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    logs = sorted((ROOT / "tests" / "golden").glob("*.mcap"))
    real = logfile.validate

    def walk() -> None:
        for p in logs:
            for _ in LogReader(p).messages():
                pass

    with tempfile.TemporaryDirectory() as tmp:
        def save() -> None:
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                replay_main(["--save", f"{tmp}/o.rrd", "--quiet", "--progress", "never", *map(str, logs)])
        save()  # warm-up: imports, Rerun
        for name, work in (("reader pass (all JSON decoded)", walk), ("--save", save)):
            on, off = [], []
            for i in range(a.repeats):
                for check, times in ((real, on), (lambda t, o: None, off))[:: 1 if i % 2 else -1]:
                    logfile.validate = check
                    t0 = time.perf_counter()
                    work()
                    times.append(time.perf_counter() - t0)
            logfile.validate = real
            m_on, m_off = statistics.median(on), statistics.median(off)
            print(f"{name}, {len(logs)} golden logs: validated {m_on:.3f} s, not validated {m_off:.3f} s "
                  f"(medians of {a.repeats}), ratio {m_on / m_off:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
