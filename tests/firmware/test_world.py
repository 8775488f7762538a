"""The host build's physics (firmware/host/world.c) against drivers/physics.py: the same
motor positions in, the same clamp force, tension and stem outcome out."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from teapluck.drivers.physics import FingerParams, FingerPhysics, Stem


def _trajectory() -> list[tuple[int, int, int]]:
    """Close both pairs onto a stem, pull it up until it separates, open again."""
    out: list[tuple[int, int, int]] = []
    for s in range(0, 1201, 5):  # closing through contact and on to crushing
        out.append((s, 0, s))
    for lift in range(0, 3001, 10):  # a pull with the upper pair geared
        out.append((900 + lift, lift, 900))
    for s in range(900, -1, -20):
        out.append((s, 0, s))
    return out


@pytest.mark.parametrize("stem", [Stem(), Stem(diameter_mm=2.2, friction=0.45, strength=3.9),
                                  Stem(placement_error_mm=2.5), Stem(diameter_mm=0.9, crush_force=3.0)])
def test_world_matches_physics(firmware_exe, stem) -> None:
    traj = _trajectory()
    lines = [" ".join(repr(float(getattr(stem, f))) for f in (
        "diameter_mm", "stiffness", "crush_force", "strength", "friction", "axial_stiffness",
        "tissue_strength", "margin_mm", "placement_error_mm"))]
    lines += [f"{a} {b} {c} 0.001" for a, b, c in traj]
    p = subprocess.run([str(firmware_exe), "--physics-trace"], input="\n".join(lines) + "\n",
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    got = [tuple(float(x) for x in ln.split()) for ln in p.stdout.splitlines()]
    ph = FingerPhysics(FingerParams(), np.random.default_rng(0), stem)
    assert len(got) == len(traj)
    for (a, b, c), g in zip(traj, got):
        for m, pos in zip(ph.motors, (a, b, c)):
            m.pos = float(pos)
        ph.t += 0.001
        ph._step_stem()
        st = ph.state
        want = (ph.force_true, ph.tension, st.crushed, st.separated, st.torn_tissue, st.slip_mm)
        assert g[0] == pytest.approx(want[0], abs=1e-9) and g[1] == pytest.approx(want[1], abs=1e-9)
        assert tuple(bool(x) for x in g[2:5]) == want[2:5]
        assert g[5] == pytest.approx(want[5], abs=1e-9)
