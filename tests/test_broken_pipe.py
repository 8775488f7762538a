"""Every command's output into a pipe whose reader has gone (``| head``): no
traceback, exit 0, and a run still runs to its end."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

MAINS = {
    "teapluck-run": "teapluck.runtime.cli",
    "teapluck-replay": "teapluck.replays.cli",
    "teapluck-sim": "teapluck.study.cli",
    "teapluck-vision": "teapluck.vision.cli",
    "teapluck-rig": "teapluck.rig.cli",
    "teapluck-device-sim": "teapluck.drivers.emulator.cli",
}


def _closed_stdout(module: str, *args: str) -> subprocess.CompletedProcess:
    """Run ``module``'s main as the console script does, its stdout a pipe with no reader."""
    r, w = os.pipe()
    os.close(r)
    try:
        code = f"import sys; from {module} import main; sys.exit(main())"
        return subprocess.run([sys.executable, "-c", code, *args], stdout=w, stderr=subprocess.PIPE,
                              text=True, timeout=300)
    finally:
        os.close(w)


@pytest.mark.parametrize("name", sorted(MAINS))
def test_help_into_a_closed_pipe(name: str) -> None:
    p = _closed_stdout(MAINS[name], "--help")
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr


def test_print_config_into_a_closed_pipe() -> None:
    p = _closed_stdout(MAINS["teapluck-run"], "--print-config")
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr


def test_a_sim_run_with_nobody_reading_its_table_runs_to_the_end(tmp_path) -> None:
    log = tmp_path / "run.mcap"
    p = _closed_stdout(MAINS["teapluck-run"], "--sim", "--plucks", "2", "--seed", "1", "--log", str(log))
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    from mcap.reader import make_reader  # the log is complete: both attempts and the summary are in it
    with log.open("rb") as f:
        topics = [ch.topic for _, ch, _ in make_reader(f).iter_messages(topics=["/machine/attempt", "/run/summary"])]
    assert topics == ["/machine/attempt", "/machine/attempt", "/run/summary"]


def test_a_summary_into_a_closed_pipe() -> None:
    from pathlib import Path
    log = Path(__file__).parent / "golden" / "sim_basic.mcap"
    p = _closed_stdout(MAINS["teapluck-replay"], "--summary", str(log))
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
