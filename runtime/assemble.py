"""The rig assembler: one place that wires a finger, a positioner, an event
source and a recorder to a core and the plucking machine.

The simulated run (:mod:`.run`), the study's trial (:mod:`teapluck.study.trial`)
and the live run (:mod:`.live`) differ in where their events come from and
what drives the finger; how the core and the machine are put together on top
of that is the same, and is here.
"""
from __future__ import annotations

from teapluck.drivers.finger import Finger
from teapluck.drivers.positioner import Positioner
from teapluck.drivers.sim import SimFinger, SimPositioner, SimWorld
from teapluck.runtime.config import Config
from teapluck.runtime.core import Core
from teapluck.runtime.machine import Plucker
from teapluck.runtime.recorder import Recorder
from teapluck.vocab.clock import ms
from teapluck.vocab.source import EventSource


def assemble(cfg: Config, source: EventSource, finger: Finger, positioner: Positioner,
             recorder: Recorder) -> tuple[Core, Plucker]:
    """The core on ``source`` driving ``finger`` and ``positioner``, every
    boundary recorded to ``recorder``, and the machine configured by ``cfg``
    attached to it."""
    core = Core(source, finger, positioner, recorder, stale_after_ns=ms(cfg.timeouts.sensor_stale_ms))
    return core, Plucker(core, cfg)


def sim_hardware(cfg: Config, world: SimWorld, command_latency_ns: int = 0) -> tuple[SimFinger, SimPositioner]:
    """The simulated finger and positioner on ``world``, configured as the
    real ones would be (force rate, protocol, the device's force limit, the
    positioner's speed)."""
    finger = SimFinger(world, cfg.finger.force_rate_hz, command_latency_ns=command_latency_ns,
                       protocol=cfg.sim.protocol, force_limit_n=cfg.control.overforce_n)
    return finger, SimPositioner(world, cfg.positioner.speed_mm_s)
