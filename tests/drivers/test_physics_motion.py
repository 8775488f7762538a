"""The shared motor model (drivers/physics.py, used by the emulator and by
SimFinger) stops at a hard limit and keeps the SYNC_PULL gearing through a
STOP of A-pull, as docs/protocol.md (section 6) and the firmware do."""
from __future__ import annotations

import numpy as np
import pytest

from teapluck.drivers.physics import FingerParams, FingerPhysics


def _run(ph: FingerPhysics, s: float) -> None:
    for _ in range(int(s * 1000)):
        ph.step(0.001)


def test_velocity_into_a_hard_limit_stops_there_and_keeps_the_flag() -> None:
    ph = FingerPhysics(FingerParams(noise_counts=0.0), np.random.default_rng(1))
    ph.set_velocity(2, 4000.0)
    _run(ph, 0.5)
    m = ph.motor_states()[2]
    assert (m.position, m.moving, m.limit) == (1200, False, True)
    ph.set_velocity(2, -1000.0)  # moving away clears it
    _run(ph, 0.05)
    assert not ph.motor_states()[2].limit and ph.motor_states()[2].moving


@pytest.mark.parametrize("motors", [(1,), (0, 1)])
def test_stop_of_a_pull_during_sync_pull_keeps_the_grip(motors) -> None:
    ph = FingerPhysics(FingerParams(noise_counts=0.0), np.random.default_rng(1))
    ph.move_to(0, 400, 4000.0)
    _run(ph, 0.2)
    ph.sync_pull(3000, 2000.0)
    _run(ph, 0.3)
    ph.stop(motors)
    _run(ph, 0.2)
    sw, pull, _ = ph.motor_states()
    assert not sw.moving and not pull.moving and pull.position < 3000
    assert abs(sw.position - pull.position - 400) <= 1
