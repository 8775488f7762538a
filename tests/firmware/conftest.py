"""The C firmware's host build and ARM image for the firmware-in-the-loop tests.

The host build is made once per session (``make -C firmware host``) when a C compiler is
there; without one every test here skips with one line saying so."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware"
HOST_EXE = FIRMWARE / "build" / "host" / "teapluck-fw"
ARM_ELF = FIRMWARE / "build" / "arm" / "teapluck-fw.elf"


def _make(target: str) -> str | None:
    """Build a firmware target; None if it built, else why not (one line)."""
    if shutil.which("make") is None or shutil.which("cc") is None:
        return "no make or C compiler: the firmware's host build is skipped"
    p = subprocess.run(["make", "-s", "-C", str(FIRMWARE), target], capture_output=True, text=True)
    if p.returncode != 0:
        return f"make -C firmware {target} failed: {(p.stderr or p.stdout).strip().splitlines()[-1:]}"
    return None


@pytest.fixture(scope="session")
def firmware_exe() -> Path:
    why = _make("host")
    if why is not None:
        pytest.skip(why)
    return HOST_EXE


@pytest.fixture(scope="session")
def arm_elf() -> Path:
    if shutil.which("arm-none-eabi-gcc") is None:
        pytest.skip("arm-none-eabi-gcc not installed: the ARM image is not built "
                    "(apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi)")
    why = _make("arm")
    if why is not None:
        pytest.fail(why)
    return ARM_ELF
