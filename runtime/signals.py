"""Stop signals: how a run hears SIGINT, SIGTERM and SIGHUP.

The one place that installs handlers for the stop signals of
:data:`teapluck.vocab.exits.STOP_SIGNALS` and puts the previous ones back.
A handler only notes the signal (or queues a stop event): the run's own
thread stops the motors, opens the grippers and finishes the log.
"""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Callable, Iterator

from teapluck.vocab.exits import STOP_SIGNALS


@contextmanager
def on_stop_signals(handler: Callable[[int], None]) -> Iterator[None]:
    """Call ``handler(signum)`` for every stop signal while the block runs.

    Only the main thread can install handlers; elsewhere (a run driven from a
    worker thread) the block runs with the handlers as they are."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {sg: signal.signal(sg, lambda signum, frame: handler(signum)) for sg in STOP_SIGNALS}
    try:
        yield
    finally:
        for sg, h in old.items():
            signal.signal(sg, h)


def signal_name(signum: int) -> str:
    """``SIGINT``, ``SIGTERM``, ...: the stop reason a signal is logged as."""
    return signal.Signals(signum).name
