"""Shared fixtures."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import pytest

from simhelpers import small_config
from teapluck.runtime.config import Config
from teapluck.runtime.run import RunResult, run_sim


@pytest.fixture
def sim_log(tmp_path: Path) -> Callable[..., tuple[Path, RunResult]]:
    # a protocol-1 finger: the host's force detectors stop the clamp, and the log
    # tests edit the force samples those detectors fire on
    def make(name: str = "run.mcap", cfg: Config | None = None) -> tuple[Path, RunResult]:
        path = tmp_path / name
        return path, run_sim(cfg or small_config(sim={"protocol": 1}), path)
    return make


@pytest.fixture(scope="session")
def dask_scheduler() -> str:
    """The address of one dask LocalCluster on 127.0.0.1 (two single-threaded
    worker processes, no dashboard) for the whole session; skipped, saying
    why, without the ``[cluster]`` extra."""
    from teapluck.vocab.cluster import dask_available

    if not dask_available():
        pytest.skip("dask.distributed is not installed (pip install 'teapluck[cluster]'): "
                    "the --executor dask tests did not run")
    import logging

    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        yield cluster.scheduler_address
