"""Log fuzzing: damaged copies of a golden log (cut at many offsets, bits
flipped, payloads mutated). Every replay mode ends with a clear message and
a defined exit status, never a traceback or a hang. Seeded and bounded
(a longer run: ``benchmarks/log_fuzz.py``)."""
from __future__ import annotations

import threading
import traceback
from pathlib import Path

import numpy as np
import pytest

from logmutate import fuzz_variants
from teapluck.replays.cli import main as replay_main

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
HANG_S = 120  # a mode that takes longer than this on a small log is hung


def run_mode(args: list[str]) -> tuple[int | None, str]:
    """``teapluck-replay args`` in a thread: (exit status, or None if it
    raised or hung; what went wrong)."""
    got: list[object] = []

    def work() -> None:
        try:
            got.append(replay_main(args))
        except BaseException:  # noqa: BLE001 - the failure being looked for
            got.append(traceback.format_exc())
    t = threading.Thread(target=work, daemon=True)
    t.start()
    t.join(HANG_S)
    if t.is_alive():
        return None, f"hung for {HANG_S} s"
    if isinstance(got[0], str):
        return None, got[0]
    return got[0], ""  # type: ignore[return-value]


@pytest.fixture(scope="module")
def variants(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz")
    rng = np.random.default_rng(2026)
    return fuzz_variants(GOLDEN / "sim_basic.mcap", folder, rng, cuts=24, flips=20, payloads=6)


@pytest.mark.parametrize("mode", [["--check"], ["--summary"]])
def test_every_damaged_log_ends_with_a_message_and_a_defined_status(variants, mode, capsys):
    for path in variants:
        code, why = run_mode([*mode, str(path)])
        out, err = capsys.readouterr()
        assert code is not None, f"{mode} {path.name}: {why}"
        assert code in (0, 1, 2), (path.name, code)
        assert "Traceback" not in err and "Traceback" not in out, (path.name, err)
        if code:
            assert err.strip() or "DIVERGED" in out, (path.name, out, err)


def test_save_of_damaged_logs_ends_cleanly(variants, tmp_path, capsys):
    for path in [v for v in variants if v.name.startswith(("payload", "flip"))][:8]:
        code, why = run_mode(["--save", str(tmp_path / "f.rrd"), "--quiet", "--masks", "none", str(path)])
        out, err = capsys.readouterr()
        assert code in (0, 1, 2), f"{path.name}: {why}"
        assert "Traceback" not in err, (path.name, err)
