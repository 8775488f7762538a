"""``teapluck-emu://``: the emulated firmware as a pyserial URL, as
pyserial's own ``loop://`` is.

``serial.serial_for_url("teapluck-emu://?seed=1&protocol=1")`` starts an
:class:`~.link.Emulator` in this process and opens its pseudo-terminal, so
``teapluck-run --port teapluck-emu://?seed=1`` runs the real serial driver
against the emulator with no second program. The query takes the options of
``teapluck-device-sim`` (its parser, one definition), ``--`` and dashes
dropped: ``seed``, ``protocol``, ``corrupt``, ``drop``, ``latency_ms``,
``jitter_ms``, ``disconnect_at``, ``no_stem``, ``stem_diameter``,
``stuck_sensor_at``, ``stall_motor``, ``stall_at``, ``drift``, ``noise``.
Every open is a freshly powered device; closing the port stops it.

:func:`register` adds this package to pyserial's handler packages; the
serial driver does that on import.
"""
from __future__ import annotations

import argparse
import sys
from typing import Any, NoReturn
from urllib.parse import parse_qsl, urlsplit

import serial

from teapluck.drivers.emulator.link import Emulator

SCHEME = "teapluck-emu"
HANDLER_PACKAGE = "teapluck.drivers.emulator"


def register() -> None:
    """Make ``teapluck-emu://`` known to ``serial.serial_for_url``. Idempotent."""
    if HANDLER_PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(HANDLER_PACKAGE)
    # pyserial imports ``<package>.protocol_<scheme>``; the scheme has a dash, so the module is
    # registered under that name rather than named so on disk
    sys.modules.setdefault(f"{HANDLER_PACKAGE}.protocol_{SCHEME}", sys.modules[__name__])


def _url_parser() -> argparse.ArgumentParser:
    from teapluck.drivers.emulator.cli import _parser

    ap = _parser()

    def error(message: str) -> NoReturn:
        raise ValueError(message)

    ap.error = error  # type: ignore[method-assign]
    return ap


def emulator_from_url(url: str) -> Emulator:
    """The emulator a ``teapluck-emu://`` URL describes; ``ValueError``
    naming what is wrong with the URL."""
    from teapluck.drivers.emulator.cli import emulator_from_args

    parts = urlsplit(url)
    if parts.scheme.lower() != SCHEME:
        raise ValueError(f"{url}: not a {SCHEME}:// URL")
    if parts.netloc or parts.path.strip("/"):
        raise ValueError(f"{url}: the emulator takes only a query (e.g. {SCHEME}://?seed=1)")
    argv: list[str] = []
    ap = _url_parser()
    flags = {a.dest: a for a in ap._actions if a.option_strings}
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        name = key.replace("-", "_")
        action = flags.get(name)
        if action is None or name in ("help", "link"):
            known = ", ".join(sorted(k for k in flags if k not in ("help", "link")))
            raise ValueError(f"{url}: unknown option {key!r} (known: {known})")
        if action.nargs == 0:  # a switch: no_stem=1 / no_stem=true / no_stem
            if value.lower() not in ("", "1", "true", "yes"):
                raise ValueError(f"{url}: {key} is a switch (1 or nothing), got {value!r}")
            argv.append(action.option_strings[0])
        else:
            argv += [action.option_strings[0], value]
    try:
        args = ap.parse_args(argv)
    except ValueError as e:
        raise ValueError(f"{url}: {e}") from None
    return emulator_from_args(args)


class Serial(serial.Serial):
    """A serial port onto an emulator of its own: :meth:`open` starts the
    emulator the URL describes and opens its pseudo-terminal, :meth:`close`
    closes it and stops the emulator. Everything else is the pty's own
    serial port."""

    emulator: Emulator | None = None

    def open(self) -> None:
        if self._port is None:
            raise serial.SerialException("Port must be configured before it can be used.")
        try:
            emu = emulator_from_url(self._port)
        except ValueError as e:
            raise serial.SerialException(str(e)) from None
        emu.start()
        url, self.portstr = self.portstr, emu.port
        try:
            super().open()
        except BaseException:
            emu.stop()
            raise
        finally:
            self.portstr = url
        self.emulator = emu

    def close(self) -> None:
        super().close()
        emu, self.emulator = self.emulator, None
        if emu is not None:
            emu.stop()


def serial_class_for_url(url: str) -> tuple[str, Any]:
    """pyserial's hook: the URL stays the port's name; the class is :class:`Serial`."""
    return url, Serial
