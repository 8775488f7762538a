"""``teapluck-replay``: look at a run log in Rerun, or check it replays exactly.

Exit status: 0 when everything asked for succeeded; 1 when ``--check`` found a
divergence or something in a log was lost or skipped; 2 for bad input (not a
log, missing file).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

EXIT_OK, EXIT_DIVERGED, EXIT_USAGE = 0, 1, 2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="teapluck-replay",
        description="Replay teapluck MCAP logs: show them in the Rerun viewer (default), save them "
                    "as .rrd, or --check that the same machine reproduces every transition and command.")
    p.add_argument("logs", nargs="+", metavar="LOG", help="MCAP log(s) written by teapluck-run")
    p.add_argument("--check", action="store_true",
                   help="re-execute the logged inputs through the machine on a virtual clock and "
                        "compare every transition and command; exit 1 on the first divergence")
    p.add_argument("--save", metavar="OUT.rrd", help="write a Rerun recording instead of spawning the viewer")
    p.add_argument("--quiet", action="store_true", help="print only problems")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from teapluck.replays.logfile import LogError

    status = EXIT_OK
    try:
        if args.check:
            status = max(status, _check(args))
        else:
            status = max(status, _view(args))
    except LogError as e:
        print(f"teapluck-replay: {e}", file=sys.stderr)
        return EXIT_USAGE
    return status


def _check(args: argparse.Namespace) -> int:
    from teapluck.replays.check import check_log

    status = EXIT_OK
    for log in args.logs:
        r = check_log(log)
        for p in r.problems:
            print(f"{log}: warning: {p}", file=sys.stderr)
        if r.ok:
            if not args.quiet:
                print(f"{log}: OK: {r.inputs} inputs replayed, {r.outputs} transitions/commands/"
                      f"detections match ({r.exit_reason})")
            if r.problems:
                status = max(status, EXIT_DIVERGED)
        else:
            assert r.divergence is not None
            print(f"{log}: DIVERGED\n{r.divergence.describe()}")
            status = EXIT_DIVERGED
    return status


def _view(args: argparse.Namespace) -> int:
    import rerun as rr

    from teapluck.replays.rerun_view import blueprint, log_to_rerun

    rec = rr.RecordingStream("teapluck", recording_id=Path(args.logs[0]).stem)
    if args.save:
        out = Path(args.save)
        if out.suffix != ".rrd":
            print(f"teapluck-replay: --save {out}: the file should end in .rrd", file=sys.stderr)
            return EXIT_USAGE
        rec.save(str(out), default_blueprint=blueprint())
    else:
        rec.spawn(default_blueprint=blueprint())
    status = EXIT_OK
    for log in args.logs:
        st = log_to_rerun(log, rec)
        for p in st.problems:
            print(f"{log}: warning: {p}", file=sys.stderr)
            status = EXIT_DIVERGED
        if not args.quiet:
            print(f"{log}: {st.force_samples} force samples, {st.frames} frames, "
                  f"{st.transitions} transitions, {st.attempts} attempts")
    rec.flush()
    if args.save and not args.quiet:
        print(f"saved {args.save}")
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
