"""Helpers for the rig tests: a connected link to a seeded firmware emulator."""
from __future__ import annotations

from contextlib import contextmanager
from typing import Callable, Iterator

import pytest

from teapluck.drivers.emulator import Emulator
from teapluck.drivers.physics import FingerParams
from teapluck.rig.link import Link, open_link
from teapluck.runtime.config import Config


@contextmanager
def emulated_link(params: FingerParams | None = None, seed: int = 0,
                  cfg: Config | None = None) -> Iterator[tuple[Emulator, Link]]:
    with Emulator(params or FingerParams(), seed=seed) as emu:
        link = open_link(emu.port, cfg or Config(), apply_calibration=False)
        try:
            yield emu, link
        finally:
            link.finger.close()


@pytest.fixture(name="emulated_link")
def _emulated_link_fixture() -> Callable[..., object]:
    """``with emulated_link(params, seed) as (emu, link): ...``"""
    return emulated_link
