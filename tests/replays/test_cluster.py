"""``teapluck-replay --check/--summary DIR --executor dask`` prints the same
bytes as the local run, on a dask cluster bound to 127.0.0.1."""
from __future__ import annotations

import shutil

import pytest

from teapluck.replays.cli import main


def _run(capsys, argv):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture
def fleet(logs, tmp_path):
    d = tmp_path / "fleet"
    d.mkdir()
    for name in ("sim_basic", "sim_slip", "sim_stop", "sim_png"):
        shutil.copy(logs / f"{name}.mcap", d / f"{name}.mcap")
    return d


def test_check_and_summary_on_a_cluster_match_the_local_run(fleet, dask_scheduler, capsys):
    # a running cluster's workers read the paths as given: absolute ones (a LocalCluster that
    # teapluck-replay starts works where the command runs, so relative paths do too)
    (fleet / "zz_not_a_log.mcap").write_bytes(b"not an mcap file at all")
    local = _run(capsys, ["--check", str(fleet)])
    dask = _run(capsys, ["--check", str(fleet), "--executor", "dask", "--scheduler", dask_scheduler])
    assert local[0] == 1 and "not an MCAP file" in local[2] and "4 OK, 1 not" in local[1]
    assert dask == local
    (fleet / "zz_not_a_log.mcap").unlink()
    local = _run(capsys, ["--summary", "--json", str(fleet)])
    dask = _run(capsys, ["--summary", "--json", str(fleet), "--executor", "dask", "--scheduler", dask_scheduler])
    assert local[0] == 0 and '"logs": 4' in local[1]
    assert dask == local


def test_executor_options_are_checked(fleet, capsys):
    assert main(["--check", str(fleet), "--scheduler", "tcp://127.0.0.1:8786"]) == 2
    assert "--scheduler goes with --executor dask" in capsys.readouterr().err
    assert main(["--check", str(fleet), "--executor", "dask", "--scheduler", "127.0.0.1"]) == 2
    assert "expected tcp://HOST:PORT" in capsys.readouterr().err
    assert main(["--save", "x.rrd", str(fleet), "--executor", "dask"]) == 2
    assert "--executor dask goes with --check or --summary" in capsys.readouterr().err
