"""``teapluck-device-sim``: the emulated firmware on a pseudo-terminal,
its path printed, until a stop signal."""
from __future__ import annotations

import argparse
import os
import signal
import threading

from teapluck.drivers import protocol as P
from teapluck.drivers.emulator.link import Emulator, LinkFaults
from teapluck.drivers.physics import FingerParams, Stem
from teapluck.vocab.events import MOTORS
from teapluck.vocab.exits import EXIT_FAIL, EXIT_OK, EXIT_USAGE, STOP_SIGNALS, signal_exit
from teapluck.vocab.terminal import add_conventions, exit_epilog, pipe_safe, setup_logging


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="teapluck-device-sim",
        description="Emulate the finger's firmware on a pseudo-terminal; connect with "
                    "teapluck-run --port <printed path>.",
        epilog=exit_epilog({EXIT_OK: "stopped by a signal or Ctrl-C", EXIT_FAIL: "the emulator failed",
                            EXIT_USAGE: "bad input (an option)"}))
    add_conventions(ap)
    ap.add_argument("--seed", type=int, default=0, help="seed of the simulated stems and noise (default 0)")
    ap.add_argument("--link", metavar="PATH", help="also make a symlink PATH -> the pty")
    ap.add_argument("--no-stem", action="store_true", help="nothing between the jaws")
    ap.add_argument("--stem-diameter", type=float, metavar="MM", help="always this stem diameter")
    g = ap.add_argument_group("link faults")
    g.add_argument("--corrupt", type=float, default=0.0, metavar="P", help="per-byte corruption probability")
    g.add_argument("--drop", type=float, default=0.0, metavar="P", help="per-frame drop probability")
    g.add_argument("--latency-ms", type=float, default=0.0, metavar="MS", help="delay of every frame, ms")
    g.add_argument("--jitter-ms", type=float, default=0.0, metavar="MS", help="random extra delay, ms")
    g.add_argument("--disconnect-at", type=float, metavar="S", help="pull the cable at S seconds")
    g = ap.add_argument_group("device faults")
    g.add_argument("--stuck-sensor-at", type=float, metavar="S", help="the gauge freezes at S seconds")
    g.add_argument("--stall-motor", choices=MOTORS, help="this motor stalls (from --stall-at on)")
    g.add_argument("--stall-at", type=float, default=0.0, metavar="S", help="when --stall-motor stalls, s (0)")
    g.add_argument("--drift", type=float, default=0.0, metavar="COUNTS_PER_S", help="sensor offset drift")
    g.add_argument("--noise", type=float, default=FingerParams.noise_counts, metavar="COUNTS",
                   help=f"gauge noise, raw counts 1 sigma (default {FingerParams.noise_counts:g})")
    ap.add_argument("--protocol", type=int, choices=P.PROTOCOL_VERSIONS, default=P.PROTOCOL_VERSION,
                    help="the highest protocol version the device speaks (1: a version 1 device)")
    return ap


def emulator_from_args(args: argparse.Namespace) -> Emulator:
    params = FingerParams(stuck_sensor_at_s=args.stuck_sensor_at, stalled_motor=args.stall_motor,
                          stall_at_s=args.stall_at, drift_counts_per_s=args.drift,
                          noise_counts=args.noise)
    faults = LinkFaults(args.corrupt, args.drop, args.latency_ms, args.jitter_ms, args.disconnect_at)
    stem = Stem(diameter_mm=args.stem_diameter) if args.stem_diameter else None
    return Emulator(params, stem, args.seed, faults, no_stem=args.no_stem,
                    protocol=getattr(args, "protocol", P.PROTOCOL_VERSION))


@pipe_safe
def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    setup_logging(args, "teapluck-device-sim")
    emu = emulator_from_args(args)
    port = emu.open_pty()
    if args.link:
        try:
            os.unlink(args.link)
        except FileNotFoundError:
            pass
        os.symlink(port, args.link)
    stop = threading.Event()
    # Explicitly: a process started in the background by a shell inherits
    # SIGINT as *ignored*, and Python then never raises KeyboardInterrupt.
    for sg in STOP_SIGNALS:
        signal.signal(sg, lambda signum, frame: _on_stop_signal(stop, signum))
    emu.start()
    print(port, flush=True)
    try:
        while not stop.wait(0.5):
            if emu.error is not None:
                return EXIT_FAIL
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
        if args.link:
            try:
                os.unlink(args.link)
            except OSError:
                pass
    fw = emu.firmware
    try:
        print(f"stopped: {len(fw.history)} stems, watchdog trips {fw.watchdog_trips}, "
              f"{emu.counters}", flush=True)
    except OSError:  # nobody reads our output any more (a closed pipe): nothing to say it to
        pass
    return EXIT_OK


SHUTDOWN_GRACE_S = 3.0


def _on_stop_signal(stop: threading.Event, signum: int) -> None:
    """A stop signal ends the process, always: the first one asks the loop to
    stop and gives the shutdown ``SHUTDOWN_GRACE_S`` (after which the process
    exits anyway: a blocked write to an unread pipe must not keep it alive);
    a second one exits at once."""
    if stop.is_set():
        os._exit(signal_exit(signum))
    stop.set()

    def exit_later() -> None:
        if not threading.Event().wait(SHUTDOWN_GRACE_S):
            os._exit(signal_exit(signum))

    threading.Thread(target=exit_later, name="shutdown-guard", daemon=True).start()


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
