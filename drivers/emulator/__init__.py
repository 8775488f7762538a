"""The finger's firmware, emulated behind a real serial link.

No hardware is here, so the STM32 firmware runs in this process instead:
:mod:`.firmware` is its behaviour with no I/O (exactly unit-testable),
:mod:`.link` puts it on a pseudo-terminal in real time with link faults,
:mod:`.cli` is ``teapluck-device-sim`` and :mod:`.url` the same emulator
in this process as the pyserial URL ``teapluck-emu://?seed=1``.
"""
from teapluck.drivers.emulator.firmware import (
    FIRMWARE_NAME, FIRMWARE_VERSION, FIRMWARE_VERSIONS, MAX_RATE_HZ, PERIOD_US_MAX, STALL_FORGIVE_US, WATCHDOG_US,
    Firmware,
)
from teapluck.drivers.emulator.link import Emulator, LinkFaults
from teapluck.drivers.emulator.url import register as register_url

register_url()  # before pyserial looks for the handler module in this package

__all__ = ["FIRMWARE_NAME", "FIRMWARE_VERSION", "FIRMWARE_VERSIONS", "MAX_RATE_HZ", "PERIOD_US_MAX",
           "STALL_FORGIVE_US", "WATCHDOG_US", "Emulator", "Firmware", "LinkFaults"]
