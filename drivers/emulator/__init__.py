"""The finger's firmware, emulated behind a real serial link.

No hardware is here, so the STM32 firmware runs in this process instead:
:mod:`.firmware` is its behaviour with no I/O (exactly unit-testable),
:mod:`.link` puts it on a pseudo-terminal in real time with link faults,
:mod:`.cli` is ``teapluck-device-sim``.
"""
from teapluck.drivers.emulator.firmware import (
    FIRMWARE_NAME, FIRMWARE_VERSION, FIRMWARE_VERSIONS, MAX_RATE_HZ, PERIOD_US_MAX, STALL_FORGIVE_US, WATCHDOG_US,
    Firmware,
)
from teapluck.drivers.emulator.link import Emulator, LinkFaults

__all__ = ["FIRMWARE_NAME", "FIRMWARE_VERSION", "FIRMWARE_VERSIONS", "MAX_RATE_HZ", "PERIOD_US_MAX",
           "STALL_FORGIVE_US", "WATCHDOG_US", "Emulator", "Firmware", "LinkFaults"]
