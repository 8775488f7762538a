"""The device factory the conformance suite is parameterised over.

``device(*argv)`` starts a fresh device with the section-11 options of
``docs/protocol.md`` (``--no-stem``, ``--stem-diameter MM``, ``--noise 0``,
``--protocol 1``, ...). Three kinds:

* ``emulator``: the emulated firmware in-process, in device time (exact, fast);
* ``emulator-pty``: ``teapluck-device-sim`` as a program on a pseudo-terminal,
  in real time: the harness for external programs, checked on a few tests
  (:data:`PTY_SMOKE`), on all with ``TEAPLUCK_CONFORMANCE_FULL=1``;
* ``external``: the program in ``$TEAPLUCK_DEVICE_EXE``, else the C firmware's
  host build ``firmware/build/host/teapluck-fw`` -- skipped, saying so, when
  neither is there.
"""
from __future__ import annotations

from typing import Callable, Iterator

import pytest

from .devices import EMULATOR_PROGRAM, ENV, FIRMWARE_EXE, Device, InProcessDevice, ProgramDevice, external_command

import os

KINDS = ["emulator", "emulator-pty", "external"]
PTY_SMOKE = {"test_doc_examples_host_to_device", "test_watchdog_stops_opens_reports_and_latches",
             "test_guarded_close_stops_at_the_force_and_holds", "test_force_limit_stops_opens_faults_and_latches",
             "test_a_version_1_device_negotiates_down", "test_garbage_does_not_feed_the_watchdog"}
FULL = "TEAPLUCK_CONFORMANCE_FULL"


@pytest.fixture(params=KINDS)
def device(request) -> Iterator[Callable[..., Device]]:
    kind = request.param
    if kind == "emulator-pty" and request.function.__name__ not in PTY_SMOKE and not os.environ.get(FULL):
        pytest.skip(f"the emulator on a pty runs the smoke set only (set {FULL}=1 for all)")
    if kind == "external":
        cmd = external_command()
        if cmd is None:
            pytest.skip(f"no external device program: set {ENV} or build {FIRMWARE_EXE.relative_to(FIRMWARE_EXE.parents[3])}")
    made: list[Device] = []

    def make(*argv: str) -> Device:
        args = ["--seed", "7", *argv]
        if kind == "emulator":
            d: Device = InProcessDevice(args)
        else:
            d = ProgramDevice(EMULATOR_PROGRAM if kind == "emulator-pty" else cmd, args)
        made.append(d)
        return d

    try:
        yield make
    finally:
        for d in made:
            d.close()
