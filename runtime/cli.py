"""``teapluck-run``: run the plucking machine on the simulated rig or a real finger.

A thin layer over :mod:`teapluck.runtime.run`: parse flags, build the
configuration, run, print the outcome table. Exit status: 0 when the run
completed, 1 when it ended in a fault, 2 for bad input, 130/143/129 when
stopped by SIGINT/SIGTERM/SIGHUP (caught from the first line of :func:`main`:
a signal during start-up stops the run before its first step).
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from teapluck.runtime.config import REAL_FRAMES_MODEL, load_config, parse_sets
from teapluck.runtime.signals import on_stop_signals, signal_name
from teapluck.vocab.errors import ConfigError
from teapluck.vocab.events import StopRequest
from teapluck.vocab.exits import EXIT_FAIL, EXIT_OK, EXIT_USAGE, SIGNAL_EXIT
from teapluck.vocab.messages import Attempt
from teapluck.vocab.terminal import StatusLine, add_conventions, exit_epilog, out, pipe_safe, setup_logging

PROG = "teapluck-run"
EXITS = {EXIT_OK: "the run completed", EXIT_FAIL: "it ended in a fault (or its log could not be written)",
         EXIT_USAGE: "bad input (an option, the configuration, a port in use, an existing --log)"}

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Run the tea-plucking machine: detect -> approach -> clamp to 4 N -> pull -> "
                    "open -> 0 N reset, logging every event, command and transition to MCAP.")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--sim", action="store_true",
                       help="run on the simulated rig (physical finger model, synthetic camera), "
                            "in virtual time as fast as the CPU allows")
    where.add_argument("--port", metavar="PORT",
                       help="serial port of the finger: a device path (/dev/ttyACM0) or a pyserial URL "
                            "(socket://host:port, rfc2217://..., loop://)")
    where.add_argument("--list-ports", action="store_true", help="list candidate serial ports and exit")
    p.add_argument("--plucks", type=int, metavar="N", help="attempts to make (run.plucks; default 5)")
    p.add_argument("--seed", type=int, metavar="S", help="seed of the simulated world (sim.seed; default 1)")
    p.add_argument("--log", metavar="PATH", help="MCAP log to write (default teapluck-<date>-<time>.mcap)")
    p.add_argument("--no-log", action="store_true", help="do not write a log")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --log file (without it an existing log is refused, exit 2)")
    p.add_argument("--realtime", action="store_true",
                   help="with --sim: pace the simulation to the wall clock")
    p.add_argument("--scene", metavar="PATH",
                   help="with --sim: show the simulated camera real labelled tiles instead of synthetic "
                        "scenes (sim.scene): a folder (images/ + labels/ YOLO polygons, e.g. "
                        "../shared/data/tea_shoot) or one tile. The world's shoots sit at the labelled "
                        "outlines, a plucked shoot is filled in from its surroundings, the frames are the "
                        "tiles' size, and the world moves to the next tile when few shoots are left")
    p.add_argument("--config", metavar="FILE", help="teapluck.toml with any settings")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one setting, e.g. --set control.clamp_force_n=3.5 (repeatable)")
    p.add_argument("--print-config", action="store_true", help="print the effective configuration as TOML, each key with its unit and allowed values "
                        "as a comment, and exit (a starting teapluck.toml)")
    p.epilog = (f"vision: vision.model = \"auto\" (the default) runs {REAL_FRAMES_MODEL!r} on real frames "
                "(--port with a camera, --sim --scene) and the paper rule ('linear') on the synthetic scenes "
                "it was designed for; --set vision.model=linear (or 'file' with vision.model_file) chooses; "
                "the log records the model run, its name and SHA-256. "
                + exit_epilog(EXITS, signals=True))
    add_conventions(p, quiet="no status line, no attempt rows and no table; errors and why the run ended "
                             "still go to stderr")
    p.add_argument("--status", action="store_true",
                   help="show the live status line even when stderr is not a terminal")
    p.add_argument("--view", action="store_true",
                   help="stream the run to a live Rerun viewer (spawned locally) while it runs")
    return p


def make_config(args: argparse.Namespace):
    cfg = load_config(args.config)
    if args.plucks is not None:
        cfg.run.plucks = args.plucks
    if args.seed is not None:
        cfg.sim.seed = args.seed
    if args.port:
        cfg.finger.port = args.port
    if args.scene is not None:
        cfg.sim.scene = args.scene
    cfg.set_many(parse_sets(args.set))
    return cfg.check()


ATTEMPT_HEADER = f"{'#':>3}  {'outcome':<13} {'clamp N':>8} {'peak N':>7} {'pull mm':>8}  detail"


def attempt_row(a: Attempt) -> str:
    """One attempt's row of the outcome table."""
    return (f"{a.attempt:>3}  {a.outcome:<13} {a.clamped_at_n:>8.3f} "
            f"{a.peak_force_n:>7.3f} {a.pull_mm:>8.2f}  {a.detail}")


def table5(summary: dict[str, Any]) -> str:
    """The run's Table 5 line (and the attempts that are not in Table 5)."""
    c = summary["counts"]
    n = summary["attempts"]
    rows = ["Table 5 | sample size | clips broken | slipping | incomplete | successful | success rate",
            f"  run   | {n:>11} | {c['clamp_broken']:>12} | {c['slipping']:>8} | {c['incomplete']:>10} | "
            f"{c['success']:>10} | {100 * summary['success_rate']:>11.1f}%"]
    extra = [f"{k.replace('_', ' ')}: {c[k]}" for k in ("no_target", "fault") if c.get(k)]
    if extra:
        rows.append("  also: " + ", ".join(extra))
    return "\n".join(rows)


def format_table(attempts: list[Attempt], summary: dict[str, Any]) -> str:
    """The outcome table: the (last 20) attempts' rows, then Table 5."""
    rows = [ATTEMPT_HEADER]
    if len(attempts) > 20:
        rows.append(f"  ... {len(attempts) - 20} earlier attempts in the log")
        attempts = attempts[-20:]
    rows += [attempt_row(a) for a in attempts]
    return "\n".join(rows + ["", table5(summary)])


@pipe_safe
def main(argv: list[str] | None = None) -> int:
    # stop signals are noted from the very start, before the run's own handlers are in
    # place (imports, vision compile, connecting); the run honours them
    early: list[int] = []
    with on_stop_signals(early.append):
        return _main(argv, early)


def _main(argv: list[str] | None, early: list[int]) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args, PROG)
    err = sys.stderr
    if args.list_ports:
        return _list_ports()
    try:
        cfg = make_config(args)
    except ConfigError as e:
        print(f"teapluck-run: configuration error: {e}", file=err)
        return EXIT_USAGE
    if args.print_config:
        print(cfg.to_toml(comments=True))
        return EXIT_OK
    if not args.sim and not args.port:
        print("teapluck-run: say where to run: --sim (simulated rig) or --port PORT (real finger); "
              "see --help", file=err)
        return EXIT_USAGE
    log = None if args.no_log else Path(args.log or time.strftime("teapluck-%Y%m%d-%H%M%S.mcap"))
    if args.port:
        if args.scene is not None:
            print("teapluck-run: --scene goes with --sim (a real camera sees the real canopy)", file=err)
            return EXIT_USAGE
        return _run_port(cfg, log, args, early)
    return _run_sim(cfg, log, args, early)


class _Status:
    """The live status line on stderr (fitted to the terminal's width,
    overwritten in place; one line per update when not a terminal), and the
    attempt rows on stdout as each attempt ends."""

    def __init__(self, args: argparse.Namespace, plucks: int) -> None:
        self.line = StatusLine(not args.quiet and (args.status or sys.stderr.isatty()))
        self.rows = not args.quiet
        self.plucks = plucks
        self.printed = 0  # the last attempt number printed as a row
        self.seen: tuple[Any, ...] | None = None

    def __call__(self, core: Any, machine: Any, camera: Any = None) -> None:
        self.seen = (core, machine, camera)
        self.attempt_rows(machine.attempts)
        if self.line.on:
            # imported when used: --help and bad options answer before cv2, numpy, mcap, rerun load
            from teapluck.runtime.status import status_line

            self.line.show(status_line(core, machine, self.plucks, core.finger, camera))

    def attempt_rows(self, attempts: list[Attempt]) -> None:
        """Print the rows of attempts that ended since the last call."""
        new = [a for a in attempts if a.attempt > self.printed]
        if not self.rows or not new:
            return
        self.line.clear()
        if self.printed == 0:
            out(ATTEMPT_HEADER)
        for a in new:
            out(attempt_row(a))
        self.printed = new[-1].attempt

    def done(self) -> None:
        """The final state on the status line (not the last one drawn,
        which may be a quarter of a second old)."""
        final = None
        if self.line.on and self.seen is not None:
            from teapluck.runtime.status import status_line

            core, machine, camera = self.seen
            final = status_line(core, machine, self.plucks, core.finger, camera)
        self.line.close(final)


def _viewer_wrap(args: argparse.Namespace):
    if not args.view:
        return None
    # imported when used: --help and bad options answer before cv2, numpy, mcap, rerun load
    from teapluck.runtime.live_view import LiveViewer, TeeRecorder, spawn_viewer

    rec = spawn_viewer()
    return lambda r: TeeRecorder(r, LiveViewer(rec))


def _report(result: Any, log: Path | None, args: argparse.Namespace, status: _Status) -> None:
    if args.quiet:  # no table; but a run that did not complete says why
        if result.faulted or not result.exit_reason.startswith("completed"):
            print(f"teapluck-run: ended: {result.exit_reason}", file=sys.stderr)
        return
    status.attempt_rows(result.attempts)  # the rows of the last attempts, not printed yet
    out()
    out(table5(result.summary))
    out(f"\nended: {result.exit_reason}")
    if log:
        out(f"log: {log}")


def _run_sim(cfg, log: Path | None, args: argparse.Namespace, early: list[int]) -> int:
    # imported when used: --help and bad options answer before cv2, numpy, mcap, rerun load
    from teapluck.runtime.recorder import LogWriteError, RecorderError
    from teapluck.runtime.run import run_sim
    from teapluck.runtime.tiles import SceneError

    got_signal: list[int] = early  # caught since main() began
    holder: dict[str, Any] = {}

    def on_signal(signum: int) -> None:
        got_signal.append(signum)
        src = holder.get("source")
        if src is not None:
            src.interrupt = StopRequest(src.t_ns, signal_name(signum))

    def on_source(src: Any) -> None:
        holder["source"] = src
        if got_signal:  # came while the run was being built: its first step is the stop
            src.interrupt = StopRequest(src.t_ns, signal_name(got_signal[0]))

    status = _Status(args, cfg.run.plucks)
    try:
        with on_stop_signals(on_signal):
            result = run_sim(cfg, log, realtime=args.realtime, recorder_wrap=_viewer_wrap(args),
                             on_source=on_source, on_status=status, overwrite=args.overwrite)
    except LogWriteError as e:  # the run was stopped safely when the log could not be written
        print(f"teapluck-run: {e}", file=sys.stderr)
        return EXIT_FAIL
    except (RecorderError, SceneError) as e:
        print(f"teapluck-run: {e}", file=sys.stderr)
        return EXIT_USAGE
    finally:
        status.done()
    _report(result, log, args, status)
    if got_signal:
        return SIGNAL_EXIT[got_signal[0]]
    return EXIT_FAIL if result.faulted else EXIT_OK


def _ask_operator(x_mm: float, y_mm: float, confirm: Any) -> None:
    """Manual positioner: the operator places the finger and presses Enter."""
    def wait() -> None:
        sys.stderr.write(f"\nplace the finger at x={x_mm:.1f} mm, y={y_mm:.1f} mm, then press Enter: ")
        sys.stderr.flush()
        if sys.stdin.readline():
            confirm()

    threading.Thread(target=wait, name="operator", daemon=True).start()


def _run_port(cfg, log: Path | None, args: argparse.Namespace, early: list[int]) -> int:
    # imported when used: --help and bad options answer before cv2, numpy, mcap, rerun load
    from teapluck.runtime.live import LiveError, run_live
    from teapluck.runtime.recorder import LogWriteError

    status = _Status(args, cfg.run.plucks)
    try:
        result, code = run_live(cfg, log, positioner_ask=_ask_operator, on_status=status,
                                recorder_wrap=_viewer_wrap(args), pending_signals=tuple(early),
                                overwrite=args.overwrite)
    except LogWriteError as e:  # the run was stopped safely when the log could not be written
        status.done()
        print(f"teapluck-run: {e}", file=sys.stderr)
        return EXIT_FAIL
    except LiveError as e:
        status.done()
        print(f"teapluck-run: {e}", file=sys.stderr)
        sig = e.signum or (early[0] if early else None)
        if sig is not None:  # stopped while starting: the signal's status, not a usage error
            return SIGNAL_EXIT.get(sig, EXIT_USAGE)
        return EXIT_USAGE
    except KeyboardInterrupt:  # a SIGINT before any handler of ours was in place
        status.done()
        print("teapluck-run: interrupted during start-up; the finger was not driven", file=sys.stderr)
        return SIGNAL_EXIT[signal.SIGINT]
    status.done()
    _report(result, log, args, status)
    c = result.counters
    if not args.quiet and c:
        print("link: " + ", ".join(f"{k} {v}" for k, v in sorted(c.items())))
    return code


def _list_ports() -> int:
    # imported when used: --help and bad options answer before cv2, numpy, mcap, rerun load
    from teapluck.drivers.serial_finger import list_ports

    ports = list_ports()
    if not ports:
        print("no serial ports found (is the finger plugged in? is this user in the dialout group?)")
    for device, desc in ports:
        print(f"{device}\t{desc}")
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
