"""The plucking machine: its phases in the paper's order, only the
transitions its table declares, and on every fault the e-stop as the first
command. Checked on a fresh simulated run and on every golden log."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from simhelpers import small_config
from teapluck.runtime.machine import PHASES, TRANSITIONS
from teapluck.runtime.run import run_sim

GOLDEN = sorted((Path(__file__).resolve().parents[1] / "golden").glob("*.mcap"))


def _records(path: Path) -> list[tuple[str, dict]]:
    with path.open("rb") as f:
        return [(ch.topic, json.loads(m.data)) for _, ch, m in
                make_reader(f).iter_messages(topics=["/machine/transition", "/finger/command"])]


def _allowed() -> set[tuple[str, str, str]]:
    out = set()
    for t in TRANSITIONS:
        for src in (t["source"] if isinstance(t["source"], list) else [t["source"]]):
            out.add((t["trigger"], src, t["dest"] or src))
    return out


def test_a_pluck_walks_the_six_phases_in_order(tmp_path: Path) -> None:
    res = run_sim(small_config(run={"plucks": 1}), tmp_path / "one.mcap")
    assert [a.outcome for a in res.attempts] == ["success"]
    moves = [(d["trigger"], d["dest"]) for topic, d in _records(tmp_path / "one.mcap")
             if topic == "/machine/transition" and not d["internal"]]
    assert moves[:7] == [("start", "cycle_detect"), ("target_found", "cycle_approach"),
                         ("arrived", "cycle_clamp"), ("force_reached", "cycle_pull"),
                         ("separated", "cycle_open"), ("released", "cycle_reset"), ("homed", "cycle_detect")]
    assert [dest.removeprefix("cycle_") for _, dest in moves[1:7]] == PHASES[1:] + ["detect"]


@pytest.mark.parametrize("log", GOLDEN, ids=lambda p: p.stem)
def test_every_recorded_transition_is_declared_and_says_why(log: Path) -> None:
    allowed = _allowed()
    moves = [d for topic, d in _records(log) if topic == "/machine/transition"]
    assert moves
    for d in moves:
        assert (d["trigger"], d["source"], d["dest"]) in allowed, d
        assert d["why"], d


@pytest.mark.parametrize("log", GOLDEN, ids=lambda p: p.stem)
def test_on_every_fault_the_e_stop_is_the_first_command(log: Path) -> None:
    recs = _records(log)
    for i, (topic, d) in enumerate(recs):
        if topic == "/machine/transition" and d["dest"].startswith("fault_"):
            first = next((c for t, c in recs[i + 1:] if t == "/finger/command"), None)
            assert first is not None and first["name"] == "estop", (d, first)


def test_the_golden_logs_hold_faults() -> None:
    """The e-stop test above means something only if the logs fault."""
    faults = {d["dest"] for log in GOLDEN for t, d in _records(log)
              if t == "/machine/transition" and d["dest"].startswith("fault_")}
    assert len(faults) >= 4, faults
