"""Fault names: the machine's fault states and the device's fault codes.

:data:`FAULTS` names the machine's fault sub-states (``fault_<name>``) and,
one for one, the ``recovery.<name>`` policies of the configuration.
:data:`DEVICE_FAULTS` is the wire protocol's FAULT code table
(``docs/protocol.md``): what the device itself reports.
"""
from __future__ import annotations

FAULTS: tuple[str, ...] = ("overforce", "slip", "stem_lost", "link_lost", "sensor_stale", "sensor_stuck",
                           "timeout", "motor_stall", "device")

HALT_ONLY: tuple[str, ...] = ("link_lost", "sensor_stale", "sensor_stuck", "motor_stall", "device")
"""Faults after which the finger's state is unknown: the only safe policy is ``halt``."""

DEVICE_FAULTS: dict[int, str] = {1: "watchdog", 2: "estop", 3: "driver", 4: "adc_saturated",
                                 5: "rx_overflow", 6: "overforce"}
