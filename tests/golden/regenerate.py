"""Regenerate the golden logs that ``tests/replays/test_golden.py`` replays
with ``teapluck-replay --check``.

    python tests/golden/regenerate.py            # all of them
    python tests/golden/regenerate.py sim_basic  # just some
    python tests/golden/regenerate.py --list

Golden logs pin the machine's behaviour: when the machine changes on
purpose (a new state, a different command, a new output field), the check
fails, and these logs must be regenerated -- review what changed
(``teapluck-replay --check`` prints the first difference), run this script,
and commit the new logs with the change.

Each source is one function ``(path) -> None`` that writes one log, listed in
:data:`SOURCES`; adding a source (the emulator's, when the serial path
exists) is adding one function and one entry. Logs stay small (well under
1 MB): a 160x120 camera at 2 fps and two plucks.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Callable

HERE = Path(__file__).resolve().parent
MAX_BYTES = 1 << 20


def _config(**sections: dict[str, Any]):
    from teapluck.runtime.config import Config

    cfg = Config()
    cfg.update({"run": {"plucks": 2}, "camera": {"width": 160, "height": 120, "fps": 2.0},
                "sim": {"shoots": 4, "seed": 1}})
    cfg.update(sections)
    return cfg.check()


def _sim(path: Path, on_source: Callable[[Any], None] | None = None, **sections: dict[str, Any]) -> None:
    from teapluck.runtime.run import run_sim

    run_sim(_config(**sections), path, on_source=on_source)


def sim_basic(path: Path) -> None:
    """Two clean plucks, JPEG frames."""
    _sim(path)


def sim_v1(path: Path) -> None:
    """Two plucks with a protocol-1 finger: the host stops the clamp."""
    _sim(path, sim={"protocol": 1})


def sim_png(path: Path) -> None:
    """Lossless frames (what-if is exact on these), another scene."""
    _sim(path, camera={"encoding": "png"}, sim={"seed": 2})


def sim_slip(path: Path) -> None:
    """A slip while pulling: fault state, recovery (retry)."""
    _sim(path, sim={"fault": "slip", "fault_at_s": 1.2})


def sim_overforce(path: Path) -> None:
    """Overforce: fault, then the next target."""
    _sim(path, sim={"fault": "overforce", "fault_at_s": 1.2})


def sim_link_lost(path: Path) -> None:
    """The link goes: a link_lost input, fault, halt."""
    _sim(path, sim={"fault": "link_lost", "fault_at_s": 1.2})


def sim_sensor_stale(path: Path) -> None:
    """The force stream stops: the sensor_stale deadline fires."""
    _sim(path, sim={"fault": "sensor_stale", "fault_at_s": 1.2})


def sim_clamp_timeout(path: Path) -> None:
    """A clamp deadline too short to reach 4 N: phase timeouts."""
    _sim(path, timeouts={"clamp_s": 0.05})


def sim_stop(path: Path) -> None:
    """An operator stop in the middle of a pluck."""
    from teapluck.vocab.events import StopRequest

    _sim(path, on_source=lambda src: src.inject(StopRequest(1_000_000_000, "operator")))


def sim_device_fault(path: Path) -> None:
    """The device reports a fault of its own while clamping."""
    from teapluck.vocab.events import DeviceFault

    _sim(path, on_source=lambda src: src.inject(DeviceFault(900_000_000, "E_STALL", "motor 2 stalled")))


def _emulator(path: Path, faults: Any = None, plucks: int = 2) -> None:
    """A live run (SerialFinger, camera thread, core thread, threaded recorder)
    against the firmware emulator on a pseudo-terminal, in real time."""
    from teapluck.drivers.emulator import Emulator, LinkFaults
    from teapluck.runtime.live import run_live

    cfg = _config(run={"plucks": plucks}, timeouts={"sensor_stale_ms": 500.0},
                  finger={"ack_timeout_ms": 250.0})  # a loaded machine answers late
    with Emulator(seed=11, faults=faults or LinkFaults()) as emu:
        cfg.finger.port = emu.port
        res, code = run_live(cfg, path, install_signals=False)
    if code != 0:
        raise SystemExit(f"regenerate.py: the emulator run ended badly ({res.exit_reason}); try again")


def emu_basic(path: Path) -> None:
    """Two plucks over the serial link to the emulator (a live log)."""
    _emulator(path)


def emu_corrupt(path: Path) -> None:
    """One pluck over a link that corrupts 1 % of the bytes."""
    from teapluck.drivers.emulator import LinkFaults

    _emulator(path, LinkFaults(corrupt_rate=0.01), plucks=1)


SOURCES: dict[str, Callable[[Path], None]] = {
    f.__name__: f for f in (sim_basic, sim_v1, sim_png, sim_slip, sim_overforce, sim_link_lost,
                            sim_sensor_stale, sim_clamp_timeout, sim_stop, sim_device_fault,
                            emu_basic, emu_corrupt)
}
"""name -> writer; the log is ``tests/golden/<name>.mcap``."""


def regenerate(names: list[str] | None = None, folder: Path = HERE) -> list[Path]:
    """Write the named (default: all) golden logs into ``folder``."""
    out = []
    for name in names or list(SOURCES):
        if name not in SOURCES:
            raise SystemExit(f"regenerate.py: unknown source {name!r} (known: {', '.join(SOURCES)})")
        path = folder / f"{name}.mcap"
        SOURCES[name](path)
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise SystemExit(f"regenerate.py: {path} is {size} bytes; golden logs must stay under {MAX_BYTES}")
        out.append(path)
    return out


def main(argv: list[str]) -> int:
    if "--list" in argv:
        for name, f in SOURCES.items():
            print(f"{name:<20} {(f.__doc__ or '').strip()}")
        return 0
    for p in regenerate([a for a in argv if not a.startswith("-")] or None):
        print(f"wrote {p} ({p.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
