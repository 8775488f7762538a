"""Shared fixtures."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import pytest
from hypothesis import settings

from simhelpers import small_config
from teapluck.runtime.config import Config
from teapluck.runtime.run import RunResult, run_sim

# Hypothesis's per-example deadline (200 ms) is a wall-clock limit: on a loaded 2-core machine it
# fails examples that are correct, so the property tests run without it (pytest-timeout bounds a hang)
settings.register_profile("teapluck", deadline=None)
settings.load_profile("teapluck")


@pytest.fixture
def sim_log(tmp_path: Path) -> Callable[..., tuple[Path, RunResult]]:
    # a protocol-1 finger: the host's force detectors stop the clamp, and the log
    # tests edit the force samples those detectors fire on
    def make(name: str = "run.mcap", cfg: Config | None = None) -> tuple[Path, RunResult]:
        path = tmp_path / name
        return path, run_sim(cfg or small_config(sim={"protocol": 1}), path)
    return make
