"""``teapluck-rig``: bring up a finger before its first pluck.

Subcommands (each ``--help`` says more; docs/guide.md walks through them):

* ``calibrate-force --port P [--weights 0,100g,400g] [--yes] [--config F] [--samples N]``
* ``jog --port P [--motor M (--mm X | --steps N)] [--home] [--check-directions] [--yes]``
  (no motion flag: interactive, commands read from stdin)
* ``calibrate-camera --pairs pairs.csv [--config F]`` and/or ``--frame IMAGE --markers out.png``
* ``selftest --port P [--log selftest.mcap] [--seconds 10]``

Exit status: 0 ok, 1 a check failed (fit rejected, self-test failed,
direction wrong), 2 bad input (flags, files, port, a move beyond the soft
limits).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Callable, TextIO

from teapluck.drivers.finger import FingerConnectError, FingerError
from teapluck.rig.link import G, RigError
from teapluck.runtime.config import Config, load_config
from teapluck.vocab.errors import ConfigError
from teapluck.vocab.exits import EXIT_FAIL, EXIT_OK, EXIT_USAGE

PROG = "teapluck-rig"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Bring up a teapluck finger: calibrate the force "
                                "sensor and the camera, jog and check the motors, run the self-test.")
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    def common(sp: argparse.ArgumentParser, port: bool = True) -> None:
        if port:
            sp.add_argument("--port", required=True, metavar="PORT",
                            help="the finger's serial port (/dev/ttyACM0, the pty teapluck-device-sim printed, "
                                 "or a pyserial URL)")
        sp.add_argument("--config", metavar="FILE", default=None,
                        help="teapluck.toml to read (and, for calibrations, to update; created if missing)")

    c = sub.add_parser("calibrate-force", help="calibrate the strain gauge with reference weights")
    common(c)
    c.add_argument("--weights", default="0,100g,200g,400g", metavar="LIST",
                   help="reference masses, comma-separated (g, kg; bare numbers are grams); the tare (0) is "
                        "always measured first (default 0,100g,200g,400g)")
    c.add_argument("--yes", action="store_true",
                   help="do not prompt between weights (scripts, or weights placed by a fixture)")
    c.add_argument("--samples", type=int, default=500, metavar="N", help="raw samples averaged per point (500)")
    c.add_argument("--settle", type=float, default=1.0, metavar="S",
                   help="seconds to let a weight come to rest before sampling (1.0)")
    c.add_argument("--max-dev", type=float, default=1.0, metavar="PERCENT",
                   help="largest deviation from the line allowed, %% of full scale (1.0)")
    c.add_argument("--dry-run", action="store_true", help="fit and show, store nothing (device or file)")

    j = sub.add_parser("jog", help="move the motors, home, check directions (interactive without flags)")
    common(j)
    j.add_argument("--motor", choices=("a_switch", "a_pull", "b_switch", "lift"),
                   help="the motor to move (lift: A-pull with A-switch geared to it)")
    amt = j.add_mutually_exclusive_group()
    amt.add_argument("--mm", type=float, help="relative move in millimetres (signed)")
    amt.add_argument("--steps", type=int, help="relative move in steps (signed)")
    j.add_argument("--home", action="store_true", help="home all motors (after any move)")
    j.add_argument("--check-directions", action="store_true",
                   help="move each motor +1 mm and back and check it went the expected way")
    j.add_argument("--yes", action="store_true", help="with --check-directions: do not ask the operator to confirm")
    j.add_argument("--speed", type=float, default=5.0, metavar="MM_S", help="jog speed, mm/s (5)")
    j.add_argument("--min-gap-mm", type=float, default=0.0, help="soft limit: smallest jaw gap (0)")
    j.add_argument("--max-lift-mm", type=float, default=25.0, help="soft limit: largest lift (25)")

    k = sub.add_parser("calibrate-camera", help="fit the camera-to-positioner homography from point pairs")
    common(k, port=False)
    k.add_argument("--pairs", metavar="CSV", help="point pairs, columns px_x,px_y,mm_x,mm_y (optional label)")
    k.add_argument("--frame", metavar="IMAGE", help="a saved camera frame to draw on")
    k.add_argument("--markers", metavar="OUT", help="write the frame with a pixel grid (and the pairs) here")
    k.add_argument("--max-rms", type=float, default=2.0, metavar="MM", help="largest RMS error accepted (2 mm)")
    k.add_argument("--dry-run", action="store_true", help="fit and show, do not write the configuration")

    s = sub.add_parser("selftest", help="check the finger: sensor, link, motors, watchdog, e-stop")
    common(s)
    s.add_argument("--log", metavar="PATH", help="MCAP log of the self-test (default selftest-<date>-<time>.mcap)")
    s.add_argument("--no-log", action="store_true", help="do not write a log")
    s.add_argument("--seconds", type=float, default=10.0, metavar="S",
                   help="force noise/drift window (10 s)")
    s.add_argument("--noise-max-mn", type=float, default=50.0, help="noise floor limit, mN 1 sigma (50)")
    s.add_argument("--drift-max-mn", type=float, default=50.0, help="drift limit over the window, mN (50)")
    s.add_argument("--move-timeout", type=float, default=3.0, metavar="S",
                   help="time a motor has to reach its position (3 s)")
    return p


def main(argv: list[str] | None = None, *, stdin: TextIO | None = None, stdout: TextIO | None = None,
         hooks: dict[str, Any] | None = None) -> int:
    """Entry point. ``stdin``/``stdout`` and ``hooks`` (e.g.
    ``{"place_weight": fn}`` to replace the operator's prompt) are for tests."""
    out = stdout or sys.stdout
    inp = stdin or sys.stdin
    hooks = hooks or {}
    args = build_parser().parse_args(argv)
    try:
        cfg = _load(args.config)
        if args.cmd == "calibrate-force":
            return _calibrate_force(args, cfg, out, inp, hooks)
        if args.cmd == "jog":
            return _jog(args, cfg, out, inp)
        if args.cmd == "calibrate-camera":
            return _calibrate_camera(args, cfg, out)
        return _selftest(args, cfg, out)
    except (ConfigError, RigError, FingerConnectError) as e:
        print(f"{PROG} {args.cmd}: {e}", file=sys.stderr)
        return EXIT_USAGE
    except FingerError as e:
        print(f"{PROG} {args.cmd}: the device: {e}", file=sys.stderr)
        return EXIT_FAIL


def _load(path: str | None) -> Config:
    """The configuration to start from: the file if it exists (a calibration
    creates it otherwise), defaults without one."""
    if path is None or not Path(path).exists():
        return load_config(None)
    return load_config(path)


def _say(out: TextIO) -> Callable[[str], None]:
    def emit(text: str) -> None:
        print(text, file=out, flush=True)
    return emit


# -- calibrate-force ---------------------------------------------------------------

def _calibrate_force(args: argparse.Namespace, cfg: Config, out: TextIO, inp: TextIO,
                     hooks: dict[str, Any]) -> int:
    # imported when used: --help and bad options answer before numpy, OpenCV and pyserial load
    from teapluck.rig.calibrate import (
        apply_calibration,
        format_result,
        parse_weights,
        run_calibration,
        store_calibration,
    )
    from teapluck.rig.link import open_link

    masses = parse_weights(args.weights)
    if args.samples < 2:
        raise RigError(f"--samples: need at least 2, got {args.samples}")
    if args.max_dev <= 0:
        raise RigError(f"--max-dev: must be > 0 %, got {args.max_dev}")
    emit = _say(out)
    place = hooks.get("place_weight")
    if place is None:
        def place(mass_kg: float, i: int, n: int) -> None:
            what = ("remove every weight from the gauge (tare)" if mass_kg == 0
                    else f"hang {mass_kg * 1000:g} g ({mass_kg * G:.4f} N) on the gauge")
            if args.yes:
                emit(f"[{i + 1}/{n}] {what}")
                return
            out.write(f"[{i + 1}/{n}] {what}, keep it still, then press Enter: ")
            out.flush()
            if not inp.readline():
                raise RigError("input ended before the calibration finished (use --yes for scripts)")
    link = open_link(args.port, cfg, apply_calibration=False)
    try:
        emit(f"connected: {link.finger.info.get('firmware')} {link.finger.info.get('firmware_version')}")
        res = run_calibration(link, masses, place, samples=args.samples, settle_s=args.settle,
                              max_dev_fraction=args.max_dev / 100.0)
        emit(format_result(res))
        if not res.ok:
            emit("calibration rejected: nothing stored (the device keeps its previous calibration)")
            return EXIT_FAIL
        if args.dry_run:
            emit("dry run: nothing stored")
            return EXIT_OK
        reading = apply_calibration(link, res)
        emit(f"stored on the device: it now reads {reading:.4f} N under the last weight "
             f"({res.points[-1].force_n:.4f} N)")
    finally:
        link.finger.close()
    path = args.config or "teapluck.toml"
    store_calibration(cfg, res, path)
    emit(f"written to {path} [calibration]: counts_per_newton = {res.counts_per_newton:.4f}, "
         f"zero_counts = {res.zero_counts:.3f}, residual_n = {res.residual_n:.5f}, "
         f"raw {res.raw_min}..{res.raw_max}, date {cfg.calibration.date}")
    return EXIT_OK


# -- jog ----------------------------------------------------------------------------

def _jog(args: argparse.Namespace, cfg: Config, out: TextIO, inp: TextIO) -> int:
    # imported when used: --help and bad options answer before numpy, OpenCV and pyserial load
    from teapluck.rig.jog import Jogger, run_interactive
    from teapluck.rig.link import SoftLimits, open_link

    if (args.mm is not None or args.steps is not None) and not args.motor:
        raise RigError("--mm/--steps need --motor (a_switch, a_pull, b_switch or lift)")
    if args.motor and args.mm is None and args.steps is None:
        raise RigError(f"--motor {args.motor}: say how far with --mm X or --steps N")
    if args.speed <= 0:
        raise RigError(f"--speed: must be > 0 mm/s, got {args.speed}")
    emit = _say(out)
    soft = SoftLimits.from_config(cfg, min_gap_mm=args.min_gap_mm, max_lift_mm=args.max_lift_mm)
    link = open_link(args.port, cfg)
    try:
        jog = Jogger(link, soft, args.speed)

        def confirm(question: str) -> bool:
            out.write(question + " [y/n] ")
            out.flush()
            return inp.readline().strip().lower() in ("y", "yes")

        scripted = args.motor or args.home or args.check_directions
        if not scripted:
            emit("interactive jog: '?' for help, 'q' to quit")
            errors = run_interactive(jog, inp, emit, confirm,
                                     prompt=lambda: (out.write("jog> "), out.flush()) and None)
            return EXIT_OK if not errors else EXIT_FAIL
        code = EXIT_OK
        if args.motor:
            steps = args.steps if args.steps is not None else int(round(args.mm * soft.steps_per_mm))
            try:
                jog.move_by(args.motor, steps)
            except RigError as e:
                emit(str(e))
                return EXIT_USAGE if str(e).startswith("refused") else EXIT_FAIL
            emit(jog.readout())
        if args.check_directions:
            for c in jog.check_directions(None if args.yes else confirm):
                emit(f"{'PASS' if c.ok else 'FAIL'} {c.motor}: {c.detail}")
                if not c.ok:
                    code = EXIT_FAIL
        if args.home:
            jog.home()
            emit("homed: " + jog.readout())
        return code
    finally:
        link.finger.close()


# -- calibrate-camera -------------------------------------------------------------------

def _calibrate_camera(args: argparse.Namespace, cfg: Config, out: TextIO) -> int:
    # imported when used: --help and bad options answer before numpy, OpenCV and pyserial load
    from teapluck.rig.camera_cal import fit_camera, format_result, read_pairs, store_homography, write_markers

    if not args.pairs and not args.frame:
        raise RigError("give --pairs CSV (to fit) and/or --frame IMAGE --markers OUT (to read points off)")
    if bool(args.frame) != bool(args.markers):
        raise RigError("--frame and --markers go together: --frame IMAGE --markers out.png")
    emit = _say(out)
    res = None
    if args.pairs:
        px, mm, labels = read_pairs(args.pairs)
        res = fit_camera(px, mm, labels, max_rms_mm=args.max_rms)
        emit(format_result(res))
    if args.frame:
        w, h = write_markers(args.frame, args.markers, res)
        emit(f"wrote {args.markers} ({w}x{h}): " + ("pairs in green, their fitted positions in red"
                                                    if res else "read the fiducials' pixel coordinates off "
                                                    "its grid into a CSV px_x,px_y,mm_x,mm_y"))
    if res is None:
        return EXIT_OK
    if not res.ok:
        emit("camera calibration rejected: the configuration is unchanged")
        return EXIT_FAIL
    if args.dry_run:
        emit("dry run: nothing written")
        return EXIT_OK
    path = args.config or "teapluck.toml"
    store_homography(cfg, res, path)
    emit(f"written to {path} [positioner] homography")
    return EXIT_OK


# -- selftest -------------------------------------------------------------------------------

def _selftest(args: argparse.Namespace, cfg: Config, out: TextIO) -> int:
    import time

    from teapluck.rig.selftest import SelftestLimits, format_table, selftest_port

    # imported when used: --help and bad options answer before numpy, OpenCV and pyserial load
    from teapluck.runtime.recorder import RecorderError

    if args.seconds <= 0:
        raise RigError(f"--seconds: must be > 0, got {args.seconds}")
    log = None if args.no_log else Path(args.log or time.strftime("selftest-%Y%m%d-%H%M%S.mcap"))
    lim = SelftestLimits(noise_max_n=args.noise_max_mn / 1000, drift_max_n=args.drift_max_mn / 1000,
                         move_timeout_s=args.move_timeout)
    emit = _say(out)
    emit(f"self-test on {args.port}: {args.seconds:g} s of force data, then the motors, watchdog, e-stop")
    try:
        res = selftest_port(args.port, cfg, log=log, seconds=args.seconds, limits=lim)
    except RecorderError as e:
        raise RigError(str(e)) from e
    emit(format_table(res))
    if log is not None:
        emit(f"log: {log}")
    return EXIT_OK if res.ok else EXIT_FAIL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
