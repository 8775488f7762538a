"""Exit codes of every teapluck command, and the signals that stop a run.

0: done; 1: the run ended in a fault, a check failed or a replay diverged;
2: bad input (an option, a file, a configuration value); a run stopped by a
signal exits as the shell reports a process killed by it (128 + the signal's
number: 130 for SIGINT, 143 for SIGTERM, 129 for SIGHUP).
"""
from __future__ import annotations

import signal

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_USAGE = 2

STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""The signals that stop a run the safe way (motors stop, grippers open, the log is finished)."""

SIGNAL_EXIT: dict[signal.Signals, int] = {sg: 128 + int(sg) for sg in STOP_SIGNALS}
"""Stop signal -> exit code."""

EXIT_INTERRUPTED = SIGNAL_EXIT[signal.SIGINT]


def signal_exit(signum: int) -> int:
    """The exit code of a process stopped by signal ``signum``."""
    return 128 + int(signum)
