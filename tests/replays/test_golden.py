"""Golden logs (tests/golden/*.mcap) replay exactly through today's machine."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from teapluck.replays.check import check_log
from teapluck.replays.cli import main as replay_main
from teapluck.replays.logs import LogReader
from teapluck.vocab.events import EVENT_TYPES

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
LOGS = sorted(GOLDEN.glob("*.mcap"))
HOW = ("If the machine changed on purpose, regenerate the golden logs and commit them with the change:\n"
       "    python tests/golden/regenerate.py\n"
       "(review the difference above first: it is what the change does to recorded runs).")
NEEDS_EMULATOR: set[str] = set()  # event kinds only an emulator source could produce


def _sources() -> dict:
    spec = importlib.util.spec_from_file_location("golden_regenerate", GOLDEN / "regenerate.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.SOURCES


def test_there_are_golden_logs_for_every_source():
    names = {p.stem for p in LOGS}
    sources = set(_sources())
    assert names == sources, (f"tests/golden/ and regenerate.SOURCES disagree: missing logs "
                              f"{sorted(sources - names)}, logs without a source {sorted(names - sources)}; "
                              f"run python tests/golden/regenerate.py")
    for p in LOGS:
        assert p.stat().st_size < 1 << 20, f"{p.name} is too big for a golden log"


@pytest.mark.parametrize("log", LOGS, ids=[p.stem for p in LOGS])
def test_golden_log_replays_exactly(log):
    try:
        r = check_log(log)
    except Exception as e:  # a configuration the machine no longer accepts, say
        pytest.fail(f"golden log {log.name} cannot be replayed: {e}\n{HOW}")
    detail = r.divergence.describe() if r.divergence else "; ".join(r.problems)
    assert r.passed, f"golden log {log.name}: {r.status}\n{detail}\n{HOW}"


def test_golden_logs_cover_every_event_kind():
    kinds = set()
    for p in LOGS:
        kinds |= {m.data.get("kind") for m in LogReader(p).messages() if isinstance(m.data, dict)}
    missing = set(EVENT_TYPES) - kinds - NEEDS_EMULATOR
    assert not missing, (f"no golden log has input events of kind {sorted(missing)}: add a source to "
                         f"tests/golden/regenerate.py that produces them, then regenerate")


def test_check_dir_cli(capsys):
    assert replay_main(["--check", "--quiet", str(GOLDEN)]) == 0, capsys.readouterr().out + "\n" + HOW
    out = capsys.readouterr().out
    assert f"{len(LOGS)} logs: {len(LOGS)} OK" in out
    for p in LOGS:
        assert p.name in out
