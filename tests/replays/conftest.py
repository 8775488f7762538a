"""Fixtures for the replay tests.

Tests of the replay machinery use logs recorded *now* by the golden sources
(``tests/golden/regenerate.py``), not the committed golden logs: those pin
the machine, and only ``test_golden.py`` should fail when it changes.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
FRESH = ("sim_basic", "sim_v1", "sim_png", "sim_slip", "sim_clamp_timeout", "sim_stop")


def golden_sources():
    spec = importlib.util.spec_from_file_location("golden_regenerate", GOLDEN / "regenerate.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def rechunk(src: Path, dst: Path, chunk_size: int = 16 << 10) -> Path:
    """Copy an MCAP log message for message into small zstd chunks (as a long
    live run has), keeping its metadata."""
    from simhelpers import rewrite_log

    rewrite_log(src, dst, None, chunk_size)
    return dst


@pytest.fixture(scope="session")
def logs(tmp_path_factory) -> Path:
    """A folder of freshly recorded small sim logs: ``logs / "sim_basic.mcap"`` ..."""
    folder = tmp_path_factory.mktemp("fresh")
    golden_sources().regenerate(list(FRESH), folder=folder)
    return folder


@pytest.fixture(scope="session")
def chunky(logs, tmp_path_factory) -> Path:
    """sim_basic in ~16 KB chunks."""
    return rechunk(logs / "sim_basic.mcap", tmp_path_factory.mktemp("chunky") / "chunky.mcap")
