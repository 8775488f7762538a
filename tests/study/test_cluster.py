"""``teapluck-sim study/compare --executor dask`` writes the same bytes as
the local run: on the LocalCluster it starts itself (127.0.0.1, no
dashboard) and on a running scheduler."""
from __future__ import annotations

import pytest

from teapluck.study.cli import main as sim_main
from teapluck.vocab.cluster import dask_available

FILES = ("study.json", "trials.csv", "table5.md")


def _files(folder, names):
    return {n: (folder / n).read_bytes() for n in names}


@pytest.mark.skipif(not dask_available(), reason="dask.distributed is not installed "
                    "(pip install 'teapluck[cluster]'): the --executor dask study did not run")
def test_study_on_its_own_local_cluster_matches_the_local_run(tmp_path, capsys):
    common = ["study", "--trials", "24", "--seed", "5", "--no-plots", "--quiet"]
    assert sim_main([*common, "--jobs", "1", "--out", str(tmp_path / "local")]) == 0
    printed = capsys.readouterr().out
    assert sim_main([*common, "--jobs", "2", "--executor", "dask", "--out", str(tmp_path / "dask")]) == 0
    assert capsys.readouterr().out == printed and "model (ground truth) | 24" in printed  # Table 5 too
    local, dask = _files(tmp_path / "local", FILES), _files(tmp_path / "dask", FILES)
    assert local == dask and b'"trials": 24' in local["study.json"]


def test_compare_on_a_running_scheduler_matches_the_local_run(tmp_path, dask_scheduler):
    common = ["compare", "noise", "--values", "0,0.1", "--trials", "10", "--no-plots", "--quiet"]
    assert sim_main([*common, "--jobs", "1", "--out", str(tmp_path / "local")]) == 0
    assert sim_main([*common, "--executor", "dask", "--scheduler", dask_scheduler,
                     "--out", str(tmp_path / "dask")]) == 0
    names = ("compare_noise.json", "compare_noise.csv", "compare_noise_trials.csv", "compare_noise.md")
    assert _files(tmp_path / "local", names) == _files(tmp_path / "dask", names)


def test_no_cluster_is_a_one_line_error(tmp_path, capsys):
    assert sim_main(["study", "--trials", "2", "--scheduler", "tcp://127.0.0.1:1",
                     "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == "teapluck-sim: --scheduler goes with --executor dask"


@pytest.mark.skipif(not dask_available(), reason="dask.distributed is not installed "
                    "(pip install 'teapluck[cluster]'): the --executor dask study did not run")
def test_the_local_cluster_keeps_off_the_dashboard_port(recwarn):
    import socket

    from teapluck.vocab.cluster import dask_executor
    with socket.socket() as busy:
        try:  # a user's own dask dashboard on 8787
            busy.bind(("127.0.0.1", 8787))
            busy.listen()
        except OSError:
            pass  # already taken by something else: the same situation
        with dask_executor(workers=1) as ex:
            assert ex.submit(pow, 2, 10).result() == 1024
    assert not [w for w in recwarn if "8787" in str(w.message)]
