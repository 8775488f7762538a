"""``teapluck-replay``: look at run logs in Rerun, check they replay exactly,
summarise them, or ask what other parameters would have done.

A LOG argument may be a folder: every ``*.mcap`` in it, in name order.

Exit status: 0 when everything asked for succeeded; 1 when ``--check`` found
a divergence, or something in a log was lost or skipped (truncated, damaged
chunk, newer format); 2 for bad input (not a log, missing file, bad option);
130 when interrupted (Ctrl-C: a ``--save`` file is finished with what was
converted until then). ``--web`` serves until Ctrl-C or SIGTERM, then stops
the server it started and exits 0.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from teapluck.vocab.errors import LogError
from teapluck.vocab.exits import EXIT_FAIL, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from teapluck.vocab.terminal import ByteProgress, add_conventions, exit_epilog, pipe_safe, progress, setup_logging

PROG = "teapluck-replay"
EXITS = {EXIT_OK: "everything asked for succeeded",
         EXIT_FAIL: "--check found a divergence, or data in a log was lost or skipped (truncated, damaged, "
                    "newer format)",
         EXIT_USAGE: "bad input (not a log, a missing file, a bad option)",
         EXIT_INTERRUPTED: "interrupted by Ctrl-C (a --save file keeps what was converted)"}

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Replay teapluck MCAP logs: show them in the Rerun viewer (default: spawn it), save "
                    "them as .rrd, serve them to a web viewer, --check that the same machine reproduces "
                    "every output, --summary their outcomes, or --what-if other parameters.",
        epilog=exit_epilog(EXITS))
    p.add_argument("logs", nargs="*", metavar="LOG", help="MCAP log(s) written by teapluck-run, or folders of them")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true",
                      help="re-execute the logged inputs through the machine on a virtual clock and compare "
                           "every output; prints the first divergence with the events around it, and a "
                           "summary table for several logs")
    mode.add_argument("--summary", action="store_true",
                      help="Table 5 of outcomes, time per state (p50/p90), attempts per minute")
    mode.add_argument("--what-if", nargs="+", metavar="KEY=VALUE", dest="what_if",
                      help="re-run the vision stage on the logged frames with vision.* changed, or find "
                           "where the force trace crosses a changed control.*_force_n threshold")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--save", metavar="OUT.rrd", help="write a Rerun recording instead of spawning the viewer")
    view.add_argument("--web", action="store_true",
                      help="serve the web viewer on 127.0.0.1 (only) and print its URL; Ctrl-C or SIGTERM stops it")
    view.add_argument("--connect", metavar="URL",
                      help="send to a running viewer (rerun+http://HOST:PORT/proxy, HOST:PORT or PORT)")
    p.add_argument("--web-port", type=int, metavar="PORT",
                   help="--web: the web viewer's HTTP port on 127.0.0.1 (default: a free one)")
    p.add_argument("--grpc-port", type=int, metavar="PORT",
                   help="--web: the port of the gRPC proxy the web viewer reads from (default: a free one)")
    p.add_argument("--footer", action=argparse.BooleanOptionalAction, default=True,
                   help="--save: end the .rrd with Rerun's manifest of its chunks (default), which "
                        "`rerun rrd verify` and random access need. Rerun keeps the manifest in memory "
                        "until the file is closed, growing with the chunks (~7,000 for an hour of log); "
                        "--no-footer keeps memory flat for very long logs (`rerun rrd optimize` adds "
                        "a footer later)")
    p.add_argument("--direct-io", action="store_true",
                   help="--save: write the .rrd past the page cache through teapluck's own O_DIRECT writer "
                        "instead of Rerun's (opt-in: it measured no faster; benchmarks/README.md)")
    p.add_argument("--masks", choices=("attempts", "all", "none"), default="attempts",
                   help="segmentation masks in the view: for the frames targets were chosen from "
                        "(default), every frame (slow: decodes each), or none")
    p.add_argument("--max-fps", type=float, metavar="N",
                   help="viewing/--save: put at most N frames per second of log time in the recording "
                        "(the log keeps them all; default: every frame)")
    p.add_argument("--allow-model-change", action="store_true",
                   help="--check: replay a log even when its vision model (name and SHA-256 in the log) is "
                        "not the one this teapluck builds from its configuration (refused by default; "
                        "--what-if vision.model=... compares two models on the logged frames)")
    p.add_argument("--json", action="store_true", help="with --summary/--what-if: JSON on stdout")
    add_conventions(p, quiet="print only problems")
    p.add_argument("--progress", choices=("auto", "always", "never"), default="auto",
                   help="progress bar on stderr (count, rate, ETA) for logs taking over a second and for "
                        "--check over several logs (auto: when stderr is a terminal and not --quiet)")
    p.add_argument("--executor", choices=("local", "dask"), default="local",
                   help="--check/--summary: where the logs are worked on: local (here, one after another; "
                        "default) or dask (spread over a dask.distributed cluster: a LocalCluster on "
                        "127.0.0.1 without dashboard, or --scheduler's; needs pip install 'teapluck[cluster]'). "
                        "The output is the same, byte for byte")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="--executor dask: use the running scheduler at this address instead of starting a "
                        "LocalCluster (its workers must see the log paths as given here)")
    p.add_argument("--web-seconds", type=float, default=None, help=argparse.SUPPRESS)  # tests: stop serving
    return p


ProgressBar = ByteProgress  # the name callers and tests know


@pipe_safe
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args, PROG)

    if args.what_if:  # `--what-if K=V LOG` reads LOG as a value: give it back
        args.logs += [w for w in args.what_if if "=" not in w]
        args.what_if = [w for w in args.what_if if "=" in w]
    try:
        logs = expand_logs(args.logs)
    except LogError as e:
        print(f"teapluck-replay: {e}", file=sys.stderr)
        return EXIT_USAGE
    if not logs:
        parser.print_usage(sys.stderr)
        print("teapluck-replay: give at least one LOG (or a folder of them)", file=sys.stderr)
        return EXIT_USAGE
    if args.max_fps is not None and not args.max_fps > 0:
        print("teapluck-replay: --max-fps must be a number > 0", file=sys.stderr)
        return EXIT_USAGE
    if not args.footer and not args.save:
        print("teapluck-replay: --no-footer goes with --save", file=sys.stderr)
        return EXIT_USAGE
    if args.allow_model_change and not args.check:
        print("teapluck-replay: --allow-model-change goes with --check", file=sys.stderr)
        return EXIT_USAGE
    for name in ("web_port", "grpc_port"):
        port = getattr(args, name)
        if port is not None and not args.web:
            print(f"teapluck-replay: --{name.replace('_', '-')} goes with --web", file=sys.stderr)
            return EXIT_USAGE
        if port is not None and not 1 <= port <= 65535:
            print(f"teapluck-replay: --{name.replace('_', '-')} {port}: must be a port number 1..65535",
                  file=sys.stderr)
            return EXIT_USAGE
    if args.json and not (args.summary or args.what_if):
        print("teapluck-replay: --json goes with --summary or --what-if", file=sys.stderr)
        return EXIT_USAGE
    from teapluck.vocab.cluster import ClusterError, check_options, executor_for

    try:
        check_options(args.executor, args.scheduler)
        if args.executor != "local" and not (args.check or args.summary):
            raise ClusterError("--executor dask goes with --check or --summary")
    except ClusterError as e:
        print(f"teapluck-replay: {e}", file=sys.stderr)
        return EXIT_USAGE
    try:
        if args.check or args.summary:
            with executor_for(args.executor, args.scheduler) as ex:
                return _check(args, logs, ex) if args.check else _summary(args, logs, ex)
        if args.what_if:
            return _what_if(args, logs)
        return _view(args, logs)
    except (LogError, ClusterError) as e:
        print(f"teapluck-replay: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:  # the recording was disconnected and its file finished on the way out
        kept = f"; {args.save} holds what was converted until then" if args.save and not args.check else ""
        print(f"teapluck-replay: interrupted{kept}", file=sys.stderr)
        return EXIT_INTERRUPTED


def expand_logs(items: list[str]) -> list[Path]:
    """Files as given; a folder becomes its ``*.mcap`` files in name order."""
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise LogError(f"{p}: folder has no *.mcap logs")
            out += found
        else:
            out.append(p)
    return out


def _progress_on(args: argparse.Namespace) -> bool:
    return args.progress == "always" or (args.progress == "auto" and sys.stderr.isatty() and not args.quiet)


def _bar(args: argparse.Namespace, log: Path) -> ByteProgress:
    return ByteProgress(log.name, _progress_on(args))


def _warn(log: Path, problems: list[str]) -> None:
    for p in problems:
        print(f"{log}: warning: {p}", file=sys.stderr)


# -- --check ------------------------------------------------------------------
def _check(args: argparse.Namespace, logs: list[Path], executor: Any = None) -> int:
    # imported when used: --help and bad options answer before pyarrow and rerun load
    from teapluck.replays.check import check_many, summary_table

    results = []
    bar = progress(len(logs), "check", "log", enabled=len(logs) > 1 and _progress_on(args))
    say = bar.write if not bar.disable else print  # rows above the bar, never through it
    for r in check_many(logs, allow_model_change=args.allow_model_change, executor=executor):
        results.append(r)
        bar.update(1)
        if r.error:
            say(f"teapluck-replay: {r.error}", file=sys.stderr)
            continue
        for p in r.problems:
            say(f"{r.path}: warning: {p}", file=sys.stderr)
        if r.ok:
            if not args.quiet:
                say(f"{r.path}: {r.status}: {r.inputs} inputs replayed, {r.outputs} outputs match "
                    f"({r.exit_reason})", file=sys.stdout)
        else:
            assert r.divergence is not None
            say(f"{r.path}: DIVERGED\n{r.divergence.describe()}", file=sys.stdout)
    bar.close()
    if len(results) > 1:
        print(summary_table(results))
    if any(r.error for r in results) and len(results) == 1:
        return EXIT_USAGE
    return EXIT_OK if all(r.passed for r in results) else EXIT_FAIL


# -- --summary ----------------------------------------------------------------
def _summary(args: argparse.Namespace, logs: list[Path], executor: Any = None) -> int:
    # imported when used: --help and bad options answer before pyarrow and rerun load
    from teapluck.replays.summary import format_summary, summarize_log, summary_json

    sums = []
    mapped = iter(executor.map(summarize_log, logs)) if executor is not None else None
    for log in logs:
        if mapped is not None:  # in order: the first bad log stops the summary, as here
            sums.append(next(mapped))
        else:
            bar = _bar(args, log)
            try:
                sums.append(summarize_log(log, progress=bar))
            finally:
                bar.close()
        _warn(log, sums[-1].problems)
    if args.json:
        print(json.dumps(summary_json(sums), indent=2))
    else:
        print(format_summary(sums))
    return EXIT_FAIL if any(s.problems for s in sums) else EXIT_OK


# -- --what-if ----------------------------------------------------------------
def _what_if(args: argparse.Namespace, logs: list[Path]) -> int:
    # imported when used: --help and bad options answer before pyarrow and rerun load
    from teapluck.replays.whatif import WhatIfError, format_report, parse_overrides, what_if

    try:
        overrides = parse_overrides(args.what_if)
    except WhatIfError as e:
        print(f"teapluck-replay: --what-if: {e}", file=sys.stderr)
        return EXIT_USAGE
    reports: list[Any] = []
    for log in logs:
        bar = _bar(args, log)
        try:
            rep = what_if(log, overrides, progress=bar)
        except WhatIfError as e:
            print(f"teapluck-replay: --what-if: {e}", file=sys.stderr)
            return EXIT_USAGE
        finally:
            bar.close()
        _warn(log, rep.problems)
        reports.append(rep)
    if args.json:
        print(json.dumps([r.to_json() for r in reports], indent=2))
    else:
        print("\n\n".join(format_report(r) for r in reports))
    return EXIT_FAIL if any(r.problems for r in reports) else EXIT_OK


# -- viewing ------------------------------------------------------------------
def _view(args: argparse.Namespace, logs: list[Path]) -> int:
    # imported when used: --help and bad options answer before pyarrow and rerun load
    from teapluck.replays import viewer
    from teapluck.replays.logs import open_log

    for log in logs:  # fail on a non-log before starting any viewer
        open_log(log)
    first_meta = open_log(logs[0]).metadata
    if args.save and not args.footer:
        viewer.quiet_footer_warning()  # before rerun is imported
    # imported when used: --help and bad options answer before pyarrow and rerun load
    import rerun as rr

    # imported when used: --help and bad options answer before pyarrow and rerun load
    from teapluck.replays.view.layout import force_axis_top, send_properties
    from teapluck.replays.view import FooterIndex, blueprint, log_to_rerun

    rec = rr.RecordingStream("teapluck", recording_id=logs[0].stem, send_properties=False)
    bp = blueprint(force_axis_top(first_meta))
    footer = FooterIndex() if args.save and args.footer else None
    served = direct = None
    try:
        if args.save:
            out = Path(args.save)
            if out.suffix != ".rrd":
                print(f"teapluck-replay: --save {out}: the file should end in .rrd", file=sys.stderr)
                return EXIT_USAGE
            direct = viewer.save(rec, out, bp, write_footer=args.footer, direct_io=args.direct_io)
        elif args.web:
            served = viewer.serve_web(grpc_port=args.grpc_port, web_port=args.web_port)
            viewer.connect(rec, served.grpc, bp)
            print(f"web viewer: {served.web_url}", flush=True)
        elif args.connect:
            viewer.connect(rec, viewer.normalise_connect_url(args.connect), bp)
        else:
            served = viewer.spawn_viewer()
            viewer.connect(rec, served.grpc, bp)
    except viewer.ViewerError as e:
        print(f"teapluck-replay: {e}", file=sys.stderr)
        return EXIT_USAGE
    status = EXIT_OK
    unwritten = False  # Rerun's own file sink failed
    stop_on_sigterm = viewer.sigterm_raises_interrupt() if served is not None and served.proc else None
    try:
        send_properties(rec, logs[0], first_meta)
        for log in logs:
            bar = _bar(args, log)
            t0 = time.perf_counter()
            try:
                st = log_to_rerun(log, rec, progress=bar, masks=args.masks, max_fps=args.max_fps, footer=footer,
                                  properties=False)
            finally:
                bar.close()
            _warn(log, st.problems)
            if st.problems:
                status = EXIT_FAIL
            if not args.quiet:
                shown = f" ({st.frames_recorded} in the recording)" if st.frames_recorded != st.frames else ""
                print(f"{log}: {st.force_samples} force samples, {st.frames} frames{shown}, {st.masks} masks, "
                      f"{st.transitions} transitions, {st.attempts} attempts "
                      f"({time.perf_counter() - t0:.1f} s)")
        try:
            rec.flush()
        except RuntimeError as e:  # Rerun's file sink gave up: a full disk, a write error (it logged why)
            if not args.save:
                raise
            print(f"teapluck-replay: --save {args.save}: could not write the recording ({e})", file=sys.stderr)
            unwritten = True
        if args.web and served is not None:
            _serve_until_interrupted(args.web_seconds, args.quiet)
    finally:
        rec.disconnect()
        if served is not None:
            served.stop()
        if stop_on_sigterm is not None:
            stop_on_sigterm()
        written = _finish_file(direct, args.save) and not unwritten
    if not written:
        return EXIT_FAIL
    if args.save and not args.quiet:
        print(f"saved {args.save}")
    return status


def _finish_file(direct: Any, save: str | None) -> bool:
    """Close the ``--save`` file's writer (the file is complete only now);
    False, with the reason on stderr, if it could not be written."""
    # imported when used: --help and bad options answer before pyarrow and rerun load
    from teapluck.replays.rrdfile import RrdWriteError

    if direct is None:
        return True
    try:
        direct.close()
    except RrdWriteError as e:
        print(f"teapluck-replay: --save {save}: {e.strerror}", file=sys.stderr)
        return False
    return True


def _serve_until_interrupted(seconds: float | None, quiet: bool) -> None:
    try:  # the notice inside: a stop right after it is still a normal end
        if not quiet:
            print("serving on 127.0.0.1; Ctrl-C or SIGTERM to stop", flush=True)
        if seconds is None:
            while True:
                time.sleep(3600)
        time.sleep(max(0.0, seconds))
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
