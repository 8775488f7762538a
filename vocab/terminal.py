"""The conventions every teapluck command shares: ``--version``, ``-v``/``-q``
logging, the exit codes in ``--help``, one progress style (tqdm, with rate
and ETA), and a status line that fits the terminal.

It sits in the vocabulary so that the CLIs of every floor (vision/ and
drivers/ included) use it without importing the runtime.
"""
from __future__ import annotations

import argparse
import functools
import logging
import os
import shutil
import sys
from importlib.metadata import PackageNotFoundError, version
from typing import Any, Callable, Iterator, Mapping, TextIO

from teapluck.vocab.exits import EXIT_FAIL, EXIT_OK, EXIT_USAGE, SIGNAL_EXIT

LOGGER = "teapluck"
"""The parent of every library logger (``logging.getLogger(__name__)`` in a
module of teapluck is below it)."""


def version_string() -> str:
    """``teapluck X.Y.Z``, as ``--version`` prints it."""
    try:
        return f"teapluck {version('teapluck')}"
    except PackageNotFoundError:  # pragma: no cover - a source tree that was never installed
        return "teapluck 0+unknown"


def exit_epilog(meanings: Mapping[int, str], signals: bool = False) -> str:
    """The ``exit status:`` paragraph of a command's ``--help``: the codes of
    the one table (:mod:`teapluck.vocab.exits`) with what each means for
    this command, and the signal codes when the command stops on them."""
    parts = [f"{code} {text}" for code, text in sorted(meanings.items())]
    if signals:
        parts.append("/".join(str(c) for c in SIGNAL_EXIT.values()) + " stopped by "
                     + "/".join(s.name for s in SIGNAL_EXIT))
    return "exit status: " + "; ".join(parts)


def add_conventions(p: argparse.ArgumentParser, *, quiet: str | None = None, version: bool = True,
                    verbosity: bool = True) -> None:
    """``--version`` and ``-v``/``--verbose``, ``-q``/``--quiet`` on ``p``.
    ``quiet`` is the command's own help for ``--quiet`` (what it leaves out;
    the log messages are then errors only). A command with subcommands puts
    ``--version`` on itself and the verbosity flags on each subcommand
    (``version=False`` / ``verbosity=False``)."""
    if version:
        p.add_argument("--version", action="version", version=version_string(),
                       help="print the version (teapluck X.Y.Z) and exit")
    if verbosity:
        p.add_argument("-v", "--verbose", action="count", default=0,
                       help="log more on stderr: -v what is being done, -vv debugging detail")
        p.add_argument("-q", "--quiet", action="store_true",
                       help=quiet or "print only problems (log messages: errors only)")


def setup_logging(args: argparse.Namespace, prog: str, stream: TextIO | None = None) -> None:
    """Send teapluck's log messages to stderr as ``prog: message``, at
    WARNING, or INFO with ``-v``, DEBUG with ``-vv``, ERROR with ``-q``."""
    v = getattr(args, "verbose", 0) or 0
    level = logging.ERROR if getattr(args, "quiet", False) else (
        logging.DEBUG if v >= 2 else logging.INFO if v == 1 else logging.WARNING)
    log = logging.getLogger(LOGGER)
    for h in list(log.handlers):
        if getattr(h, "_teapluck_cli", False):
            log.removeHandler(h)
    h = logging.StreamHandler(stream or sys.stderr)
    h._teapluck_cli = True  # type: ignore[attr-defined]
    h.setFormatter(logging.Formatter(f"{prog}: %(message)s"))
    log.addHandler(h)
    log.setLevel(level)
    log.propagate = False


def fit_width(line: str, stream: TextIO | None = None) -> str:
    """``line`` cut to the terminal's width (one column spare, so the cursor
    never wraps to a new line)."""
    cols = shutil.get_terminal_size((80, 24)).columns
    return line if len(line) < cols else line[: max(1, cols - 2)] + "…"


class StatusLine:
    """A line on stderr overwritten in place on a terminal (cut to its
    width, so it never wraps and scrolls), one line per update otherwise;
    :meth:`close` leaves the last state standing, not a stale one."""

    def __init__(self, on: bool, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stderr
        self.on = on
        self.tty = self.stream.isatty()
        self.last = ""

    def show(self, line: str) -> None:
        if not self.on:
            return
        self.last = line
        if self.tty:
            self.stream.write("\r" + fit_width(line) + "\x1b[K")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def clear(self) -> None:
        """Take the line off the terminal (before printing a row above it)."""
        if self.on and self.tty and self.last:
            self.stream.write("\r\x1b[K")
            self.stream.flush()

    def close(self, final: str | None = None) -> None:
        if final is not None:
            self.show(final)
        if self.on and self.tty and self.last:
            self.stream.write("\n")
            self.stream.flush()
        self.last = ""


def progress(total: float | None, desc: str, unit: str = "it", *, enabled: bool = True,
             unit_scale: bool = False, delay_s: float = 0.0, stream: TextIO | None = None) -> Any:
    """The one progress bar of every long job (tqdm): count, rate and ETA on
    stderr, fitted to the terminal's width. ``enabled=False`` (``--quiet``,
    not a terminal) gives a bar that draws nothing; ``delay_s`` shows it only
    for work that takes longer than that."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, unit_scale=unit_scale, disable=not enabled,
                file=stream or sys.stderr, dynamic_ncols=True, leave=True, mininterval=0.25,
                delay=delay_s)


class ByteProgress:
    """A ``progress(done, total)`` callback (bytes of a log read so far)
    drawing :func:`progress`'s bar, shown once the log takes over
    ``delay_s`` (short logs print nothing)."""

    def __init__(self, label: str, enabled: bool, delay_s: float = 1.0) -> None:
        self.label, self.enabled, self.delay = label, enabled, delay_s
        self.bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            self.bar = progress(total, self.label, "B", unit_scale=True, delay_s=self.delay)
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def progress_wanted(args: argparse.Namespace, stream: TextIO | None = None) -> bool:
    """Draw progress: a terminal, and not ``--quiet``."""
    return not getattr(args, "quiet", False) and (stream or sys.stderr).isatty()


def walk_parsers(p: argparse.ArgumentParser, name: str = "") -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """``p`` and every subcommand's parser below it, with their names."""
    yield name or p.prog, p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub_name, sub in a.choices.items():
                yield from walk_parsers(sub, f"{name or p.prog} {sub_name}")


__all__ = ["EXIT_FAIL", "EXIT_OK", "EXIT_USAGE", "LOGGER", "ByteProgress", "StatusLine", "add_conventions", "exit_epilog",
           "fit_width", "progress", "progress_wanted", "setup_logging", "version_string", "walk_parsers"]


def stdout_gone() -> None:
    """Point stdout at the null device: its reader went away (``| head``),
    so what is printed from now on is dropped instead of raising."""
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, sys.stdout.fileno())
    finally:
        os.close(null)


def out(text: str = "") -> None:
    """Print a line of a command's results to stdout, flushed. When the reader
    has gone, the rest of the output is dropped and the command carries on
    (a run keeps running: the finger does not depend on who reads its table)."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        stdout_gone()


def pipe_safe(main: Callable[..., int]) -> Callable[..., int]:
    """Wrap a console script's ``main``: a reader that stops early (``| head``)
    ends the output quietly with exit 0, never with a traceback."""
    @functools.wraps(main)
    def run(*args: Any, **kwargs: Any) -> int:
        try:
            code = main(*args, **kwargs)
            sys.stdout.flush()  # inside the guard: the flush at exit would raise outside it
            return code
        except BrokenPipeError:
            stdout_gone()
            return EXIT_OK
    return run
