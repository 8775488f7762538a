"""runtime.signals: the one place stop-signal handlers are installed."""
from __future__ import annotations

import signal

from teapluck.runtime.signals import on_stop_signals, signal_name
from teapluck.vocab.exits import STOP_SIGNALS


def test_handlers_are_installed_for_the_block_and_restored() -> None:
    before = {sg: signal.getsignal(sg) for sg in STOP_SIGNALS}
    got: list[int] = []
    with on_stop_signals(got.append):
        for sg in STOP_SIGNALS:
            signal.raise_signal(sg)
    assert got == [int(sg) for sg in STOP_SIGNALS]
    assert {sg: signal.getsignal(sg) for sg in STOP_SIGNALS} == before


def test_signal_names_are_the_logged_stop_reasons() -> None:
    assert [signal_name(sg) for sg in STOP_SIGNALS] == ["SIGINT", "SIGTERM", "SIGHUP"]
